"""Graph policies for tasks whose observation is a tree of bodies (the robot tasks).

Observation contract (batch-first, ``N`` = padded node count, ``N <= max_nodes``):

- ``obs["nodes"]``: float32 ``[B, N, F_stage]`` node features, zeros on padding;
- ``obs["node_mask"]``: bool ``[B, N]`` valid nodes, node 0 being the root (always valid);
- ``obs["parent"]``: int64 ``[B, N]`` parent index within the same graph, -1 for the root and padding;
- ``obs["slot"]``: int64 ``[B, N]`` body identity in ``[0, max_nodes)``, selecting the weights of the
  joint-specialised layers;
- ``obs["stage"]``: float32 ``[B, 3]`` one-hot skeleton / attribute / control (read by the critic).

Per stage:

- ``"skeleton"``: ``obs["action_mask"]`` bool ``[B, N, 3]``; actions int64 ``[B, N]``, one categorical
  choice per valid node (padding actions are ignored and returned as 0);
- ``"attribute"``: ``obs["attr_mask"]`` bool ``[B, N, 5]``; actions float32 ``[B, N, 5]``, Gaussian per
  entry, only ``True`` entries count (others are ignored and returned as 0);
- ``"control"``: ``obs["act_mask"]`` bool ``[B, N]``; actions float32 ``[B, N]``, Gaussian per node, only
  actuated nodes count (others are ignored and returned as 0).

The log-probability of an action is the sum of its counted per-node (per-entry) terms, and so is
the entropy.

Network (per stage, no shared weights), Transform2Act's: running normalisation of the node
features (clip ±5), ``Linear(F, 64)`` without activation, three ``GraphConv(64, 64, aggr="add")``
+ ReLU over the parent↔child edges, then a joint-specialised tanh MLP (one weight set per
``slot``) whose output layer is scaled by 0.1 with zero bias. Gaussian stages have a learned
state-independent log-std per action entry (control 0, attribute -2.3). The critic normalises
the node features in the control stage's column layout (see :meth:`GraphPolicy._critic_input`)
plus the stage one-hot, runs the same ``Linear`` + three ``GraphConv`` layers of 64 and a
``[512, 256]`` tanh MLP on the root node's embedding.

Batching: the valid nodes of all graphs of a batch form one disjoint-union graph, processed by a
single forward pass; per-graph sums (log-probabilities, entropies) are segment sums over it.

Normalisation statistics change only in :meth:`GraphPolicy.update_normalizers`, never in
``act``, ``value`` or ``evaluate``; the trainer calls it once per collected batch, best after the
PPO update of that batch, so that the update sees the statistics the actions were sampled with.
The statistics are buffers of the module, so ``state_dict`` carries them.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
import torch
from torch import nn
from torch_geometric.nn import GraphConv

from edison.models.categorical import choose, masked_logits
from edison.tasks.robots.body import STAGES
SKELETON_CHOICES = 3
ATTRIBUTE_DIM = 5
OUT_DIMS = {"skeleton": SKELETON_CHOICES, "attribute": ATTRIBUTE_DIM, "control": 1}
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class RunningNorm(nn.Module):
    """Per-feature running mean/variance normalisation with clipping.

    Statistics are accumulated in float64 (exact merging of batches of any size) and applied in
    the input's dtype. Before the first update it is the identity (followed by the clip).
    """

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-8):
        super().__init__()
        self.clip = clip
        self.eps = eps
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of the rows of ``x`` ``[M, dim]``."""
        n_b = x.shape[0]
        if n_b == 0:
            return
        xb = x.detach().to(torch.float64)
        mean_b = xb.mean(0)
        var_b = xb.var(0, unbiased=False)
        n_a = self.count.clone()
        total = n_a + n_b
        delta = mean_b - self.mean
        m2 = self.var * n_a + var_b * n_b + delta.square() * (n_a * n_b / total)
        self.mean += delta * (n_b / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = self.mean.to(x.dtype)
        std = torch.sqrt(self.var + self.eps).to(x.dtype)
        return ((x - mean) / std).clamp(-self.clip, self.clip)


class SlotMLP(nn.Module):
    """A tanh MLP with one set of weights per slot (body identity): node ``i`` is transformed by
    the weights of ``slot[i]``; the output layer is scaled by ``out_scale`` and has zero bias.

    Initialisation (Transform2Act's joint-specialised layers): each layer's weights are one
    ``[num_slots, out, in]`` tensor drawn with ``kaiming_uniform_(a=√5)``, whose fan-in for a 3-D
    tensor is ``out × in``, so weights and biases are ``U(±1/√(out·in))``: √out times narrower than
    an ``nn.Linear`` of the same shape. They are stored transposed, ``[num_slots, in, out]``, for
    ``h @ w``.

    The nodes come sorted by slot (:func:`build_graph` numbers them so): each slot present runs
    its contiguous block of rows through its own layers (a loop over slots, never over graphs),
    with no gather before and no scatter after.
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], out_dim: int, num_slots: int, out_scale: float = 0.1):
        super().__init__()
        sizes = [in_dim, *hidden, out_dim]
        self.num_slots = num_slots
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i in range(len(sizes) - 1):
            d_in, d_out = sizes[i], sizes[i + 1]
            w = torch.empty(num_slots, d_out, d_in)
            nn.init.kaiming_uniform_(w, a=math.sqrt(5))  # bound 1/sqrt(fan_in), fan_in = d_out * d_in
            bound = 1.0 / math.sqrt(d_out * d_in)
            b = torch.empty(num_slots, d_out).uniform_(-bound, bound)
            w = w.transpose(1, 2).contiguous()
            if i == len(sizes) - 2:
                w.mul_(out_scale)
                b.zero_()
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor, runs: "SlotRuns") -> torch.Tensor:
        """``[M, out]`` for the rows ``x`` ``[M, in]``, sorted by slot as ``runs`` says."""
        if sum(runs.counts) != x.shape[0]:
            raise ValueError(f"the slot runs cover {sum(runs.counts)} rows, the input has {x.shape[0]}")
        if runs.slots and (runs.slots[0] < 0 or runs.slots[-1] >= self.num_slots):
            raise ValueError(f"slots must lie in [0, {self.num_slots}), got {list(runs.slots)}")
        if torch.is_grad_enabled():
            # unbind once per layer: its backward stacks the per-slot gradients in one operation
            # (indexing w[s] per slot would allocate a full-size zero gradient per slot).
            layers = [(w.unbind(0), b.unbind(0)) for w, b in zip(self.weights, self.biases)]
        else:  # no backward: index only the slots present
            layers = list(zip(self.weights, self.biases))
        last = len(layers) - 1
        # split (not slices): its backward is one cat, where slices would each fill a zeroed
        # copy of the whole input
        outs = []
        for s, h in zip(runs.slots, x.split(runs.counts)):
            for i, (w, b) in enumerate(layers):
                h = torch.addmm(b[s], h, w[s])
                if i < last:
                    h = torch.tanh(h)
            outs.append(h)
        return torch.cat(outs) if outs else x.new_zeros(0, self.weights[-1].shape[-1])


class SlotRuns(NamedTuple):
    """Rows sorted by slot, as runs: the slots present (ascending) and their row counts."""

    slots: tuple[int, ...]
    counts: tuple[int, ...]

    @staticmethod
    def of(slot: torch.Tensor) -> "SlotRuns":
        """The runs of ``slot`` ``[M]``, which must be sorted (ascending)."""
        if slot.numel() > 1 and not bool((slot[1:] >= slot[:-1]).all()):
            raise ValueError("the rows must be sorted by slot (build_graph numbers nodes so)")
        slots, counts = torch.unique_consecutive(slot, return_counts=True)
        return SlotRuns(tuple(slots.tolist()), tuple(counts.tolist()))


class NeighbourSum(torch.autograd.Function):
    """``x + adj @ y`` for a symmetric sparse CSR ``adj`` (a batch's parent↔child adjacency):
    each node's own row plus the sum of its neighbours' rows, one sparse ``addmm``. ``adj`` is
    its own transpose, so ``y``'s gradient is ``adj @ grad``, the same sparse matmul again."""

    @staticmethod
    def forward(ctx, adj: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        ctx.adj = adj
        return torch.addmm(x, adj, y)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return None, grad, ctx.adj @ grad


def adjacency(edge_index: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """The float32 CSR matrix ``A[dst, src] = 1`` of an edge list holding every edge in both
    directions and none twice (so ``A`` is symmetric)."""
    src, dst = edge_index[0], edge_index[1]
    order = torch.argsort(dst, stable=True)
    crow = torch.zeros(num_nodes + 1, dtype=torch.long, device=edge_index.device)
    crow[1:] = torch.cumsum(torch.bincount(dst, minlength=num_nodes), 0)
    with warnings.catch_warnings():  # torch marks CSR tensors "beta" once per process
        warnings.simplefilter("ignore")
        return torch.sparse_csr_tensor(crow, src[order], torch.ones(src.numel(), device=edge_index.device),
                                       (num_nodes, num_nodes), check_invariants=False)


class GraphStack(nn.Module):
    """``Linear(in_dim, dim)`` without activation, then ``layers`` × (GraphConv(aggr="add") → ReLU):
    Transform2Act's ``GNNSimple`` (its ``in_fc``, then the convolutions).

    The layers are an ``nn.Linear`` (``pre``) and torch_geometric ``GraphConv`` modules, which
    hold the weights. :meth:`forward` computes exactly what ``conv(x, edge_index)`` computes on
    ``pre(x)``, ``lin_rel(sum of the neighbours' features) + lin_root(x)``, without the generic
    message-passing machinery, which costs more than the arithmetic on graphs this small
    (``tests/test_gnn.py`` checks both agree): both linear maps run as one matmul, and the
    neighbour sum is then one ``index_add_`` of the transformed features over the edges (the sum
    and the linear map commute), or, given the batch's sparse adjacency ``adj`` (large batches),
    one sparse matmul. As ``pre`` has no activation, it is folded into the first layer's
    matmul (``[W_rel; W_root] · W_pre`` is ``[2 dim, in_dim]``, and ``in_dim`` is smaller than
    ``dim``). Where only some nodes' outputs are read (``at``, e.g. the roots), the last layer is
    computed for those alone. :meth:`forward_pyg` runs the modules themselves.
    """

    #: Below this many nodes, computing every node and reading rows ``at`` costs fewer operations
    #: than selecting them (small batches are bound by per-operation overhead, not arithmetic).
    partial_min_nodes = 1024

    def __init__(self, in_dim: int, dim: int, layers: int):
        super().__init__()
        if layers < 1:
            raise ValueError(f"a graph stack needs at least one GraphConv layer, got {layers}")
        self.dim = dim
        self.pre = nn.Linear(in_dim, dim)
        self.convs = nn.ModuleList([GraphConv(dim, dim, aggr="add") for _ in range(layers)])

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor, at: torch.Tensor | None = None,
                adj: torch.Tensor | None = None) -> torch.Tensor:
        """Node features ``[M, dim]``, or only the rows of nodes ``at`` (``[len(at), dim]``);
        ``adj``, if given, is :func:`adjacency` of ``edge_index``."""
        src, dst = edge_index[0], edge_index[1]
        d = self.dim
        partial = len(self.convs) - 1 if at is not None and x.shape[0] >= self.partial_min_nodes else -1
        if partial == 0:  # a single layer, computed at `at` alone: apply the input map first
            x = self.pre(x)
        for i, conv in enumerate(self.convs):
            rel, root = conv.lin_rel, conv.lin_root
            if i == partial:
                # only the nodes `at`: sum the raw neighbours into them, then one matmul of [sum | self]
                pos = torch.full((x.shape[0],), -1, dtype=torch.long, device=x.device)
                pos.index_copy_(0, at, torch.arange(at.numel(), device=x.device))
                e = (pos.index_select(0, dst) >= 0).nonzero().squeeze(1)
                agg = x.new_zeros(at.numel(), x.shape[1]).index_add_(
                    0, pos.index_select(0, dst.index_select(0, e)), x.index_select(0, src.index_select(0, e)))
                w = torch.cat([rel.weight, root.weight], 1)  # [d, 2 in]
                return torch.relu(torch.addmm(rel.bias, torch.cat([agg, x.index_select(0, at)], 1), w.t()))
            if adj is not None:  # two matmuls (each output contiguous for the sparse matmul)
                if i == 0:
                    pw, pb = self.pre.weight, self.pre.bias
                    y_rel = torch.addmm(rel.weight @ pb, x, (rel.weight @ pw).t())
                    y_root = torch.addmm(torch.addmv(rel.bias, root.weight, pb), x, (root.weight @ pw).t())
                else:
                    y_rel = x @ rel.weight.t()
                    y_root = torch.addmm(rel.bias, x, root.weight.t())
                x = torch.relu(NeighbourSum.apply(adj, y_root, y_rel))
                continue
            w = torch.cat([rel.weight, root.weight])  # [2d, in]
            if i == 0:  # pre folded in: [W_rel; W_root] (W_pre x + b_pre)
                y = torch.addmm(w @ self.pre.bias, x, (w @ self.pre.weight).t())
            else:
                y = x @ w.t()
            y_rel, y_root = y.split(d, 1)
            x = torch.relu((y_root + rel.bias).index_add_(0, dst, y_rel.index_select(0, src)))
        return x if at is None else x.index_select(0, at)

    def forward_pyg(self, x: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
        x = self.pre(x)
        for conv in self.convs:
            x = torch.relu(conv(x, edge_index))
        return x


class StageActor(nn.Module):
    """One stage's actor: norm → Linear → GraphConv stack → joint-specialised MLP."""

    def __init__(self, in_dim: int, out_dim: int, num_slots: int, hidden: Sequence[int], gnn_dim: int,
                 gnn_layers: int):
        super().__init__()
        self.norm = RunningNorm(in_dim)
        self.gnn = GraphStack(in_dim, gnn_dim, gnn_layers)
        self.head = SlotMLP(gnn_dim, hidden, out_dim, num_slots, out_scale=0.1)

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor, slot: torch.Tensor,
                rows: torch.Tensor | None = None, adj: torch.Tensor | None = None) -> torch.Tensor:
        """Per-node outputs ``[M, out]``; given ``rows``, computed for those nodes only (the last
        GraphConv layer and the head), the other rows being zeros. ``adj``: see
        :meth:`GraphStack.forward`."""
        h = self.norm(x)
        if rows is None:
            return self.head(self.gnn(h, edge_index, adj=adj), SlotRuns.of(slot))
        out = self.head(self.gnn(h, edge_index, at=rows, adj=adj), SlotRuns.of(slot.index_select(0, rows)))
        return out.new_zeros(x.shape[0], out.shape[1]).index_copy(0, rows, out)


class GraphCritic(nn.Module):
    """norm → Linear → GraphConv stack → tanh MLP on the root nodes → value."""

    def __init__(self, in_dim: int, gnn_dim: int, gnn_layers: int, hidden: Sequence[int]):
        super().__init__()
        self.norm = RunningNorm(in_dim)
        self.gnn = GraphStack(in_dim, gnn_dim, gnn_layers)
        layers: list[nn.Module] = []
        d = gnn_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.Tanh()]
            d = h
        out = nn.Linear(d, 1)
        with torch.no_grad():
            out.weight.mul_(0.1)
            out.bias.zero_()
        layers.append(out)
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor, edge_index: torch.Tensor, root: torch.Tensor,
                adj: torch.Tensor | None = None) -> torch.Tensor:
        return self.mlp(self.gnn(self.norm(x), edge_index, at=root, adj=adj)).squeeze(-1)


class Graph(NamedTuple):
    """A batch of trees flattened into one graph of its ``M`` valid nodes, numbered by slot
    (stable: within a slot, graph after graph), so that the joint-specialised layers read each
    slot's nodes as one contiguous block."""

    num_graphs: int  # B
    width: int  # N
    valid: torch.Tensor  # int64 [M]: node i's position in the flattened [B * N]
    batch: torch.Tensor  # int64 [M]: graph of each node
    edge_index: torch.Tensor  # int64 [2, E]: parent<->child, both directions
    root: torch.Tensor  # int64 [B]: node index of each graph's root
    slot: torch.Tensor  # int64 [M], ascending
    adj: torch.Tensor | None  # float32 sparse CSR [M, M] of edge_index; large batches only


#: From this many nodes on, :func:`build_graph` adds the sparse adjacency and the graph layers sum
#: neighbours with it (one sparse matmul) instead of ``index_select`` + ``index_add_``; on small
#: batches building it costs more than it saves.
ADJACENCY_MIN_NODES = 1024


def build_graph(obs: Mapping[str, Any], layers: bool = True) -> Graph:
    """The disjoint union of the batch's trees (vectorised, no loop over graphs); without
    ``layers`` (no graph layer will run on it) the sparse adjacency is not built."""
    mask = torch.as_tensor(obs["node_mask"]).bool()
    if mask.dim() != 2:
        raise ValueError(f"node_mask must be [B, N], got shape {tuple(mask.shape)}")
    b, n = mask.shape
    if b and not bool(mask[:, 0].all()):
        raise ValueError("node 0 (the root) must be valid in every graph")
    flat = mask.reshape(-1)
    slot_flat = torch.as_tensor(obs["slot"]).long().reshape(-1)
    positions = flat.nonzero().squeeze(1)
    valid = positions.index_select(0, torch.argsort(slot_flat.index_select(0, positions), stable=True))
    node_id = torch.full_like(slot_flat, -1)  # node index of each flat position (where valid)
    node_id.index_copy_(0, valid, torch.arange(valid.numel(), device=valid.device))
    batch = torch.div(valid, n, rounding_mode="floor")
    parent = torch.as_tensor(obs["parent"]).long().reshape(-1).index_select(0, valid)
    child = (parent >= 0).nonzero().squeeze(1)
    parent_child = parent.index_select(0, child)
    if child.numel() and not bool((parent_child < n).all()):
        raise ValueError("parent indices must lie within the graph")
    parent_pos = batch.index_select(0, child) * n + parent_child
    if child.numel() and not bool(flat.index_select(0, parent_pos).all()):
        raise ValueError("a valid node's parent must be a valid node of the same graph")
    par = node_id.index_select(0, parent_pos)
    edge_index = torch.stack([torch.cat([child, par]), torch.cat([par, child])])
    root = node_id.index_select(0, torch.arange(b, device=mask.device) * n)
    m = valid.numel()
    adj = adjacency(edge_index, m) if layers and m >= ADJACENCY_MIN_NODES else None
    return Graph(b, n, valid, batch, edge_index, root, slot_flat.index_select(0, valid), adj)


def _segment_sum(values: torch.Tensor, batch: torch.Tensor, num_graphs: int) -> torch.Tensor:
    return values.new_zeros(num_graphs).index_add(0, batch, values)


def _scatter_back(values: torch.Tensor, g: Graph) -> torch.Tensor:
    """Per-node values ``[M, ...]`` → ``[B, N, ...]`` with zeros on padding."""
    out = values.new_zeros((g.num_graphs * g.width, *values.shape[1:]))
    out.index_copy_(0, g.valid, values)
    return out.reshape(g.num_graphs, g.width, *values.shape[1:])


def _gather_nodes(x: Any, g: Graph) -> torch.Tensor:
    """``[B, N, ...]`` → the valid nodes' rows ``[M, ...]``."""
    t = torch.as_tensor(x)
    return t.reshape(g.num_graphs * g.width, *t.shape[2:]).index_select(0, g.valid)


class GraphPolicy(nn.Module):
    """Skeleton, attribute and control actors and one critic over body graphs.

    ``node_dims`` maps each stage present (a subset of ``"skeleton"``, ``"attribute"``,
    ``"control"``) to its node-feature width; ``max_nodes`` bounds the slots (body identities);
    ``hidden`` are the joint-specialised MLP's hidden widths (default ``(128, 128)``).

    Column layout (Transform2Act's, one for every stage): a stage narrower than the widest is
    taken to hold the widest stage's first ``leading_features`` columns and its last ones (the
    robots' design stages: the depth one-hot (4) and the 5 design values of the control layout
    ``[depth, simulation, design]``). The critic reads every stage in the widest layout, with
    zeros in the columns the stage lacks (the simulation features of a design step), so a column
    of its input and of its running normalisation always holds the same feature.
    """

    #: ``evaluate`` reads the module and writes nothing: PPO may call it from several threads.
    parallel_evaluate = True

    def __init__(self, node_dims: Mapping[str, int], max_nodes: int, seed: int = 0,
                 hidden: Sequence[int] | None = None, *, gnn_dim: int = 64, gnn_layers: int = 3,
                 critic_hidden: Sequence[int] = (512, 256), control_log_std: float = 0.0,
                 attribute_log_std: float = -2.3, leading_features: int = 4):
        super().__init__()
        unknown = set(node_dims) - set(STAGES)
        if unknown or not node_dims:
            raise ValueError(f"node_dims must name stages among {STAGES}, got {sorted(node_dims)}")
        if max_nodes < 1:
            raise ValueError(f"max_nodes must be positive, got {max_nodes}")
        self.node_dims = {s: int(node_dims[s]) for s in STAGES if s in node_dims}
        self.max_nodes = int(max_nodes)
        self.hidden = tuple(hidden) if hidden is not None else (128, 128)
        self.critic_node_dim = max(self.node_dims.values())
        self.leading_features = int(leading_features)
        narrow = {s: d for s, d in self.node_dims.items() if d < self.critic_node_dim}
        if narrow and not 0 <= self.leading_features <= min(narrow.values()):
            raise ValueError(f"leading_features must lie in [0, {min(narrow.values())}] (the narrowest "
                             f"stage's width), got {leading_features}")
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # initialisation from the run's seed, global state restored below
        try:
            self.actors = nn.ModuleDict({
                s: StageActor(d, OUT_DIMS[s], self.max_nodes, self.hidden, gnn_dim, gnn_layers)
                for s, d in self.node_dims.items()
            })
            self.critic = GraphCritic(self.critic_node_dim + len(STAGES), gnn_dim, gnn_layers, critic_hidden)
        finally:
            torch.random.set_rng_state(gen_state)
        init_log_std = {"attribute": (attribute_log_std, ATTRIBUTE_DIM), "control": (control_log_std, 1)}
        self.log_std = nn.ParameterDict({
            s: nn.Parameter(torch.full((dim,), float(v))) for s, (v, dim) in init_log_std.items() if s in self.node_dims
        })

    def actor_parameters(self) -> list:
        return list(self.actors.parameters()) + list(self.log_std.parameters())

    def critic_parameters(self) -> list:
        return list(self.critic.parameters())

    # -- inputs ------------------------------------------------------------------------------
    def _node_features(self, stage: str, obs: Mapping[str, Any], g: Graph) -> torch.Tensor:
        if stage not in self.node_dims:
            raise ValueError(f"unknown stage {stage!r}; this policy has {list(self.node_dims)}")
        x = _gather_nodes(obs["nodes"], g).float()
        if x.shape[-1] != self.node_dims[stage]:
            raise ValueError(f"stage {stage!r} expects {self.node_dims[stage]} node features, got {x.shape[-1]}")
        return x

    def _critic_input(self, obs: Mapping[str, Any], g: Graph, x: torch.Tensor) -> torch.Tensor:
        """``[M, critic_node_dim + 3]``: the node features in the widest stage's layout (a narrower
        stage's leading columns first, its other columns last, zeros between) and the stage
        one-hot."""
        m, f = x.shape
        c = self.critic_node_dim
        out = x.new_zeros(m, c + len(STAGES))
        k = self.leading_features if f < c else f
        out[:, :k] = x[:, :k]
        out[:, c - (f - k) : c] = x[:, k:]
        out[:, c:] = torch.as_tensor(obs["stage"]).to(x.dtype).index_select(0, g.batch)
        return out

    def _forward(self, stage: str, obs: Mapping[str, Any], actor: bool = True, counted_only: bool = False,
                 critic: bool = True):
        """The graph, the actor's per-node outputs and the stage's mask of counted entries
        (both ``None`` unless ``actor``), and the values (``None`` unless ``critic``).
        With ``counted_only`` the actor runs only where the mask counts an entry (e.g. the
        motorised bodies): the other nodes' outputs, never read, are zeros."""
        g = build_graph(obs)
        x = self._node_features(stage, obs, g)
        out = mask = None
        if actor:
            mask = self._stage_mask(stage, obs, g)
            rows = None
            if counted_only and g.valid.numel() >= GraphStack.partial_min_nodes:
                counted = mask if mask.dim() == 1 else mask.any(-1)
                if not bool(counted.all()):
                    rows = counted.nonzero().squeeze(1)
            out = self.actors[stage](x, g.edge_index, g.slot, rows, g.adj)
        value = self.critic(self._critic_input(obs, g, x), g.edge_index, g.root, g.adj) if critic else None
        return g, out, mask, value

    # -- distributions -------------------------------------------------------------------------
    def _stage_mask(self, stage: str, obs: Mapping[str, Any], g: Graph) -> torch.Tensor:
        key = {"skeleton": "action_mask", "attribute": "attr_mask", "control": "act_mask"}[stage]
        return _gather_nodes(obs[key], g).bool()

    def _log_prob_entropy(self, stage: str, mask: torch.Tensor, g: Graph, out: torch.Tensor,
                          a: torch.Tensor, entropy: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Per-graph log-probability of the valid nodes' actions ``a`` (``[M, ...]``) and, if
        asked, the entropy."""
        ent = None
        if stage == "skeleton":
            logp_all = torch.log_softmax(masked_logits(out, mask), dim=-1)
            lp = logp_all.gather(-1, a.long().unsqueeze(-1)).squeeze(-1)
            if entropy:
                ent = -torch.where(mask, logp_all.exp() * logp_all, torch.zeros_like(logp_all)).sum(-1)
        else:
            log_std = self.log_std[stage]
            mean = out if stage == "attribute" else out.squeeze(-1)
            if stage == "control":
                log_std = log_std.squeeze(0)
            a = torch.where(mask, a.float(), torch.zeros_like(mean))  # ignored entries stay finite in the backward pass
            z = (a - mean) * torch.exp(-log_std)
            zeros = torch.zeros_like(mean)
            lp = torch.where(mask, -0.5 * z.square() - log_std - _HALF_LOG_2PI, zeros)
            if entropy:
                ent = torch.where(mask, (0.5 + _HALF_LOG_2PI + log_std).expand_as(mean), zeros)
            if stage == "attribute":
                lp = lp.sum(-1)
                ent = ent.sum(-1) if entropy else None
        lp = _segment_sum(lp, g.batch, g.num_graphs)
        return lp, (_segment_sum(ent, g.batch, g.num_graphs) if entropy else None)

    # -- torch side (used by PPO) ----------------------------------------------------------------
    def evaluate(self, stage: str, obs: Mapping[str, Any], actions: Any):
        """``(log_prob [B], entropy [B], value [B])`` as differentiable float32 tensors."""
        g, out, mask, value = self._forward(stage, obs, counted_only=True)
        logp, ent = self._log_prob_entropy(stage, mask, g, out, _gather_nodes(actions, g))
        return logp, ent, value

    def heads(self, stage: str, obs: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The raw per-node outputs, scattered to ``[B, N, ...]`` (zeros on padding): ``logits``
        (skeleton, masked) or ``mean`` (attribute ``[B, N, 5]``, control ``[B, N]``), the stage's
        ``log_std`` where it has one, and the critic's ``value`` ``[B]``."""
        g, out, mask, value = self._forward(stage, obs)
        res = {"value": value}
        if stage == "skeleton":
            res["logits"] = _scatter_back(masked_logits(out, mask), g)
        else:
            res["mean"] = _scatter_back(out if stage == "attribute" else out.squeeze(-1), g)
            res["log_std"] = self.log_std[stage]
        return res

    @torch.no_grad()
    def update_normalizers(self, stage: str, obs: Mapping[str, Any]) -> None:
        """Merge this batch's valid nodes into the stage actor's and the critic's statistics."""
        g = build_graph(obs, layers=False)
        x = self._node_features(stage, obs, g)
        self.actors[stage].norm.update(x)
        self.critic.norm.update(self._critic_input(obs, g, x))

    # -- numpy side (used by rollouts) -----------------------------------------------------------
    @torch.no_grad()
    def act(self, stage: str, obs: Mapping[str, np.ndarray], deterministic: bool,
            generator: torch.Generator | None):
        """Actions (mode if ``deterministic``, else sampled with ``generator`` only) and their
        log-probabilities (float64 ``[B]``); the critic does not run (see :meth:`value`)."""
        if not deterministic and generator is None:
            raise ValueError("sampling needs a torch.Generator")
        g, out, mask, _ = self._forward(stage, obs, counted_only=True, critic=False)
        if stage == "skeleton":
            a = choose(torch.log_softmax(masked_logits(out, mask), dim=-1), deterministic, generator)
        else:
            mean = out if stage == "attribute" else out.squeeze(-1)
            if deterministic:
                a = mean
            else:
                std = self.log_std[stage].exp()
                if stage == "control":
                    std = std.squeeze(0)
                a = mean + std * torch.randn(mean.shape, generator=generator)
            a = torch.where(mask, a, torch.zeros_like(a))
        logp, _ = self._log_prob_entropy(stage, mask, g, out, a, entropy=False)
        return _scatter_back(a, g).numpy(), logp.numpy().astype(np.float64)

    @torch.no_grad()
    def value(self, stage: str, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        *_, value = self._forward(stage, obs, actor=False)
        return value.numpy().astype(np.float64)
