"""The graph policy and PPO against Transform2Act (github Khrylx/Transform2Act, commit 23c5f0a).

Every expected number here is taken from Transform2Act's files (named with their line in a
comment), never from edison's own output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from edison.models.gnn import GraphPolicy, SlotMLP

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors: one thread is fastest and steadiest

NODE_DIMS = {"skeleton": 9, "attribute": 9, "control": 18}


# -- 4. initialisation of the joint-specialised layers -------------------------------------------------
# design_opt/models/jsmlp.py:12  W = zeros(max_index, out_dim, input_dim)
# design_opt/models/jsmlp.py:28  init.kaiming_uniform_(self.W, a=math.sqrt(5))
# design_opt/models/jsmlp.py:29-31  bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)), fan_in of W
# design_opt/models/jsmlp.py:53-55  rescale_linear: output W *= 0.1, b *= 0 (hopper.yml:16 rescale_linear true)
# design_opt/cfg/hopper.yml:14-15  index MLP hdims [128, 128]; gnn hdims [64, 64, 64] (line 11)
T2A_KAIMING_A = math.sqrt(5)
T2A_OUT_SCALE = 0.1
T2A_HDIMS = (128, 128)
T2A_GNN_DIM = 64


def t2a_index_linear_bound(d_in: int, d_out: int) -> float:
    """torch's kaiming_uniform_ bound, gain·√(3 / fan_in) with gain = √(2 / (1 + a²)), for a
    ``[max_index, out, in]`` tensor, whose fan_in is ``out · in`` (torch counts dim 1 as the input
    feature maps and dims 2: as the receptive field)."""
    fan_in = d_out * d_in
    gain = math.sqrt(2.0 / (1.0 + T2A_KAIMING_A ** 2))
    return gain * math.sqrt(3.0 / fan_in)


@pytest.mark.parametrize("out_dim", [3, 5, 1])  # skeleton logits, attribute means, control mean
def test_joint_specialised_init_matches_index_linear(out_dim):
    num_slots = 40
    torch.manual_seed(0)  # the draws below are tested against their distribution: fix them
    mlp = SlotMLP(T2A_GNN_DIM, T2A_HDIMS, out_dim, num_slots)
    sizes = [T2A_GNN_DIM, *T2A_HDIMS, out_dim]
    assert len(mlp.weights) == 3
    for i, (w, b) in enumerate(zip(mlp.weights, mlp.biases)):
        d_in, d_out = sizes[i], sizes[i + 1]
        assert w.shape == (num_slots, d_in, d_out) and b.shape == (num_slots, d_out)
        bound = t2a_index_linear_bound(d_in, d_out)
        bias_bound = 1.0 / math.sqrt(d_out * d_in)
        last = i == len(sizes) - 2
        if last:
            bound *= T2A_OUT_SCALE
        w64, b64 = w.detach().double(), b.detach().double()
        assert w64.abs().max() <= bound * (1 + 1e-6)
        assert w64.abs().max() >= 0.98 * bound  # uniform over the whole interval
        n = w64.numel()  # U(-B, B): mean 0 ± B/√(3n), std B/√3 · (1 ± 0.45/√n); five standard errors
        assert abs(w64.std().item() - bound / math.sqrt(3.0)) < 5 * 0.45 / math.sqrt(n) * bound / math.sqrt(3.0)
        assert abs(w64.mean().item()) < 5 * bound / math.sqrt(3.0 * n)
        if last:
            assert torch.equal(b, torch.zeros_like(b))
        else:
            assert b64.abs().max() <= bias_bound * (1 + 1e-6)
            assert b64.abs().max() >= 0.9 * bias_bound
    # the hidden layer 128 -> 128: 1/128, against nn.Linear's 1/sqrt(128) (sqrt(128) ~ 11.3x wider)
    assert t2a_index_linear_bound(128, 128) == pytest.approx(1.0 / 128)


def test_policy_heads_use_the_index_linear_init():
    pol = GraphPolicy(NODE_DIMS, 13, seed=0)
    for stage, actor in pol.actors.items():
        w = actor.head.weights[1]  # the hidden 128 -> 128 layer
        assert w.abs().max() <= t2a_index_linear_bound(128, 128) * (1 + 1e-6)
        assert w.abs().max() >= 0.98 * t2a_index_linear_bound(128, 128)


# -- 8. input layers ---------------------------------------------------------------------------------------
# design_opt/models/gnn.py:18  self.in_fc = nn.Linear(in_dim, hdims[0])
# design_opt/models/gnn.py:57  x = self.in_fc(x)  (no activation), then per layer (:63-64)
#                              x = gconv(x, edge_index); x = relu(x)  (act defaults to relu, :20-22)
# design_opt/models/transform2act_policy.py:150-158 (execution; skeleton/attribute alike):
#                              norm -> GNNSimple -> JSMLP  (no skel/attr/control_pre_mlp in hopper.yml)
# design_opt/models/transform2act_critic.py:69-76: norm -> GNNSimple (value_specs.gnn_specs) -> MLP -> head
T2A_GNN_LAYERS = 3  # hopper.yml:11 hdims [64, 64, 64]


def _t2a_gnn_simple(stack, x, edge_index):
    """Transform2Act's GNNSimple order, with edison's modules: in_fc, then (GraphConv, relu)."""
    x = torch.nn.functional.linear(x, stack.pre.weight, stack.pre.bias)
    for conv in stack.convs:
        x = torch.relu(conv(x, edge_index))
    return x


def test_input_linear_without_activation_in_actors_and_critic():
    from edison.models.gnn import SlotRuns, build_graph
    from test_gnn import random_obs, tensors

    pol = GraphPolicy(NODE_DIMS, 8, seed=1)
    rng = np.random.default_rng(0)
    for stage in NODE_DIMS:
        pol.update_normalizers(stage, random_obs(rng, stage, rng.integers(1, 9, size=20)))
    for stage, width in NODE_DIMS.items():
        actor = pol.actors[stage]
        assert isinstance(actor.gnn.pre, torch.nn.Linear)
        assert (actor.gnn.pre.in_features, actor.gnn.pre.out_features) == (width, T2A_GNN_DIM)
        assert len(actor.gnn.convs) == T2A_GNN_LAYERS
        obs = random_obs(rng, stage, [1, 4, 8, 3])
        if stage == "skeleton":
            obs["action_mask"][:] = True  # raw logits
        g = build_graph(obs)
        x = torch.as_tensor(obs["nodes"]).reshape(-1, width)[g.valid]
        with torch.no_grad():
            heads = pol.heads(stage, tensors(obs))
            h = _t2a_gnn_simple(actor.gnn, actor.norm(x), g.edge_index)
            want = actor.head(h, SlotRuns.of(g.slot))
            got = heads["logits" if stage == "skeleton" else "mean"].reshape(g.num_graphs * g.width, -1)[g.valid]
            torch.testing.assert_close(got, want.reshape(got.shape), rtol=1e-5, atol=1e-6)
            c = pol.critic
            assert (c.gnn.pre.in_features, c.gnn.pre.out_features) == (NODE_DIMS["control"] + 3, T2A_GNN_DIM)
            xc = pol._critic_input(tensors(obs), g, x)
            value = c.mlp(_t2a_gnn_simple(c.gnn, c.norm(xc), g.edge_index)[g.root]).squeeze(-1)
            torch.testing.assert_close(heads["value"], value, rtol=1e-5, atol=1e-6)


# -- 5. the critic's column layout at every stage --------------------------------------------------------
# design_opt/envs/hopper.py:263  obs = concatenate([attr_fixed_obs, sim_obs, design_obs]) at every stage
# design_opt/cfg/hopper.yml:71 + hopper.py:223  attr_fixed = depth one-hot of max_body_depth = 4 (hopper.yml:77)
# design_opt/envs/hopper.py:202,206  sim: root [angle, height, 3 qvel], others [q, 0, qdot, 0, 0] -> 5
# design_opt/cfg/hopper.yml:83-102  design: offset (xz, 2), size, ext_start, gear -> 5
# design_opt/envs/hopper.py:315,300  design steps run at qpos0 with zero velocity: 2-D sim features are 0
# design_opt/models/transform2act_agent.py:105  state_dim = attr_fixed + sim + design
# design_opt/models/transform2act_critic.py:17,60-64  + one-hot stage flag (3) appended last
# design_opt/models/transform2act_policy.py:170,194  design actors read obs[:, :attr_fixed] + obs[:, -design:]
T2A_ATTR_FIXED = 4
T2A_SIM_2D = 5
T2A_DESIGN = 5
T2A_FLAG = 3


def test_critic_columns_keep_one_layout_at_every_stage():
    from edison.models.gnn import build_graph, _gather_nodes
    from edison.tasks.robots import body as rb
    from edison.tasks.robots.task import Locomotion2DTask

    task = Locomotion2DTask()
    pol = task.make_policy(task.train_defaults["hidden"], 0)
    r = rb.seed_robot("locomotion2d")
    for _ in range(2):
        r = rb.apply_skeleton(r, rb.skeleton_mask(r)[:, rb.ADD].astype(np.int64))
    r = rb.apply_attributes(r, np.random.default_rng(0).normal(0, 0.5, (r.n_bodies, 5)))
    env = task.make_control_env(1)
    env.reset(np.arange(1), [r], [0])
    control = env.observe(np.arange(1))
    width = T2A_ATTR_FIXED + T2A_SIM_2D + T2A_DESIGN
    assert pol.critic_node_dim == width and control["nodes"].shape[-1] == width
    depth = slice(0, T2A_ATTR_FIXED)
    sim = slice(T2A_ATTR_FIXED, T2A_ATTR_FIXED + T2A_SIM_2D)
    design = slice(T2A_ATTR_FIXED + T2A_SIM_2D, width)
    flag = slice(width, width + T2A_FLAG)
    ctrl_in = None
    for step, stage in [(0, "skeleton"), (task.skeleton_steps, "attribute"), (None, "control")]:
        obs = control if step is None else task.design_observe([r], step)
        t = {k: torch.as_tensor(v) for k, v in obs.items()}
        g = build_graph(t)
        x = _gather_nodes(t["nodes"], g).float()
        c = pol._critic_input(t, g, x).numpy()
        assert c.shape == (r.n_bodies, width + T2A_FLAG)
        if stage == "control":
            ctrl_in = c
            np.testing.assert_array_equal(c[:, :width], control["nodes"][0, g.valid.numpy()])  # node i: body valid[i]
        else:  # the design actor's input is [depth, design]; the critic's puts them in place
            np.testing.assert_array_equal(c[:, depth], x[:, :T2A_ATTR_FIXED].numpy())
            np.testing.assert_array_equal(c[:, sim], 0.0)
            np.testing.assert_array_equal(c[:, design], x[:, T2A_ATTR_FIXED:].numpy())
        np.testing.assert_array_equal(c[:, flag], np.tile(np.eye(3)[["skeleton", "attribute", "control"].index(stage)],
                                                          (r.n_bodies, 1)))
        if stage == "attribute":  # the same robot: depth and design columns agree with control's
            design_in = c
    np.testing.assert_array_equal(design_in[:, depth], ctrl_in[:, depth])
    np.testing.assert_allclose(design_in[:, design], ctrl_in[:, design], rtol=0, atol=1e-6)
    # the running statistics of the design columns see design values only
    pol.update_normalizers("attribute", task.design_observe([r] * 3, task.skeleton_steps))
    mean = pol.critic.norm.mean.numpy()
    np.testing.assert_array_equal(mean[sim], 0.0)
    np.testing.assert_allclose(mean[design], design_in[:, design].mean(0), rtol=0, atol=1e-6)


# -- 6. skeleton actions: an unmasked categorical, forbidden choices are no-ops --------------------------
# design_opt/envs/hopper.py:38  skel_num_action = 3 (enable_remove defaults to True, utils/config.py:67)
# design_opt/envs/hopper.py:43-47  allow_add_body: depth >= min_body_depth and depth < max_body_depth - 1
#                                  and len(child) < max_nchild
# design_opt/envs/hopper.py:49-55  allow_remove_body: depth >= min_body_depth + 1 and no child
# design_opt/envs/hopper.py:59-63  apply_skel_action: `if a == 1 and allow_add_body` / `if a == 2 and
#                                  allow_remove_body`: a forbidden choice does nothing
# design_opt/utils/config.py:66  min_body_depth 1;  cfg/*.yml  max_body_depth 4
# design_opt/envs/hopper.py:45  max_nchild defaults to 3;  design_opt/cfg/ant.yml:80-81  max_nchild 2
# design_opt/models/transform2act_policy.py:207  skel_dist = Categorical(logits=skel_logits) (no mask),
#                                  skel_uniform_prob 0 (:30)
T2A_MIN_BODY_DEPTH = 1
T2A_MAX_BODY_DEPTH = 4
T2A_MAX_NCHILD = {"swimmer": 3, "locomotion2d": 3, "gapcrosser": 3, "locomotion3d": 2}
T2A_SKEL_ACTIONS = 3
ROBOTS = ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]


def t2a_allowed(robot, name):
    """``[n, 3]``: Transform2Act's allow_add_body / allow_remove_body for each body (no-op always)."""
    out = np.zeros((robot.n_bodies, T2A_SKEL_ACTIONS), bool)
    out[:, 0] = True
    for i, b in enumerate(robot.bodies):
        kids = len(robot.children[i])
        out[i, 1] = (b.depth >= T2A_MIN_BODY_DEPTH and b.depth < T2A_MAX_BODY_DEPTH - 1
                     and kids < T2A_MAX_NCHILD[name])
        out[i, 2] = b.depth >= T2A_MIN_BODY_DEPTH + 1 and kids == 0
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_forbidden_skeleton_choices_are_no_ops(name):
    from edison.tasks.robots import body as rb
    from edison.tasks.robots.task import RobotTask

    task = RobotTask(name)
    assert task.mask_skeleton is False  # the default is the reference's
    rng = np.random.default_rng(1)
    designs = [task.null_design()] * 24
    for t in range(task.skeleton_steps):
        obs = task.design_observe(designs, t)
        n = np.array([d.n_bodies for d in designs])
        valid = obs["node_mask"]
        assert obs["action_mask"][valid].all()  # every choice is open to every body
        assert (obs["action_mask"][~valid] == [True, False, False]).all()
        actions = rng.integers(0, T2A_SKEL_ACTIONS, size=valid.shape)
        new = task.design_apply(designs, t, actions)
        for b, d in enumerate(designs):
            allowed = t2a_allowed(d, name)
            a = actions[b, : n[b]]
            np.testing.assert_array_equal(rb.skeleton_mask(d), allowed)
            want = rb.apply_skeleton(d, np.where(allowed[np.arange(n[b]), a], a, 0))
            assert new[b] == want
        designs = new
    with pytest.raises(ValueError, match="forbidden must be one of"):
        rb.apply_skeleton(designs[0], np.zeros(designs[0].n_bodies, np.int64), forbidden="skip")
    # the masked version stays available
    with pytest.raises(ValueError, match="mask_skeleton"):
        RobotTask(name, mask_skeleton="yes")
    masked = RobotTask(name, mask_skeleton=True)
    obs = masked.design_observe(designs, 0)
    for b, d in enumerate(designs):
        np.testing.assert_array_equal(obs["action_mask"][b, : d.n_bodies], t2a_allowed(d, name))


def test_skeleton_log_prob_is_the_unmasked_categoricals():
    from edison.tasks.robots.task import Locomotion2DTask

    task = Locomotion2DTask()
    pol = task.make_policy([128, 128], 0)
    with torch.no_grad():  # spread the logits away from uniform
        pol.actors["skeleton"].head.weights[-1].mul_(3000.0)
    gen = torch.Generator().manual_seed(0)
    designs = [task.null_design()] * 64
    for t in range(3):
        obs = task.design_observe(designs, t)
        a, lp = pol.act("skeleton", obs, False, gen)
        free = dict(obs, action_mask=np.ones_like(obs["action_mask"]))
        with torch.no_grad():
            logits = pol.heads("skeleton", {k: torch.as_tensor(v) for k, v in free.items()})["logits"]
        m = obs["node_mask"]
        per_node = torch.distributions.Categorical(logits=logits[torch.as_tensor(m)]).log_prob(torch.as_tensor(a[m]))
        want = np.bincount(np.nonzero(m)[0], per_node.double().numpy(), minlength=len(designs))
        np.testing.assert_allclose(lp, want, rtol=1e-5, atol=1e-5)
        designs = task.design_apply(designs, t, a)


def test_untrained_designs_grow_less_without_the_mask():
    """Measured: the untrained skeleton policy (near-uniform logits) gives fewer bodies when forbidden
    choices are no-ops (a third of each body's probability mass) than when they are masked out
    (locomotion2d, 5 steps, 2000 designs x 3 seeds: 3.60 against 4.36 bodies)."""
    from edison.tasks.robots.task import RobotTask

    means = {}
    for mask in (False, True):
        task = RobotTask("locomotion2d", mask_skeleton=mask)
        pol = task.make_policy([128, 128], 0)
        gen = torch.Generator().manual_seed(0)
        designs = [task.null_design()] * 600
        for t in range(task.skeleton_steps):
            a, _ = pol.act("skeleton", task.design_observe(designs, t), False, gen)
            designs = task.design_apply(designs, t, a)
        means[mask] = float(np.mean([d.n_bodies for d in designs]))
    print(f"\n[untrained designs] locomotion2d mean bodies: unmasked {means[False]:.2f}, masked {means[True]:.2f}")
    assert 3.3 < means[False] < 3.9 and 4.05 < means[True] < 4.65 and means[True] - means[False] > 0.4


# -- 7. PPO: minibatches, losses, optimiser ------------------------------------------------------------------
# design_opt/agents/transform2act_agent.py:274-276  perm = shuffle(arange(n)) each epoch
# design_opt/agents/transform2act_agent.py:250-256,282-286  batch_design (true in every cfg, e.g.
#        hopper.yml:3): indices regrouped by use_transform_action 0 (skeleton), 1 (attribute), 2 (control),
#        each group keeping the shuffled order
# design_opt/agents/transform2act_agent.py:288-290  optim_iter_num = floor(n / mini_batch_size): the short
#        last minibatch is dropped;  :45  use_mini_batch = mini_batch_size < min_batch_size (else the full batch)
# khrylib/rl/agents/agent_pg.py:22  value_loss = (values_pred - returns).pow(2).mean(), own Adam (:23-25), no clip
# design_opt/agents/transform2act_agent.py:44  policy_grad_clip = [(policy_net.parameters(), 40)]
# design_opt/agents/transform2act_agent.py:128,133  torch.optim.Adam(..., lr, weight_decay) -> eps 1e-8 (torch's)
# design_opt/agents/transform2act_agent.py:308-315  surr = -min(r A, clamp(r, 1 -/+ clip) A).mean(), no entropy
# design_opt/cfg/hopper.yml:38,52,55-58  policy_lr 5e-5, value_lr 3e-4, clip 0.2, batch 50000, minibatch 2048,
#        10 epochs
T2A_STAGE_ORDER = ("skeleton", "attribute", "control")
T2A_POLICY_GRAD_CLIP = 40.0
T2A_ADAM_EPS = 1e-8


def t2a_minibatches(perm, stage_of, size):
    inds = [[], [], []]
    for i in perm:
        inds[stage_of[i]].append(i)
    order = inds[0] + inds[1] + inds[2]
    return [np.array(order[k * size : (k + 1) * size]) for k in range(len(order) // size)]


@pytest.mark.parametrize("n,size", [(1000, 64), (1024, 128), (300, 2048), (5000, 2048)])
def test_minibatches_sorted_by_stage_partial_dropped(n, size):
    from edison.core.ppo import minibatch_indices

    rng = np.random.default_rng(n)
    stage_of = rng.choice(3, size=n, p=[0.02, 0.01, 0.97])
    got = minibatch_indices(n, stage_of, size, np.random.default_rng(7), by_stage=True, drop_partial=True)
    perm = np.random.default_rng(7).permutation(n)
    want = t2a_minibatches(perm, stage_of, size) if n >= size else [perm[np.argsort(stage_of[perm], kind="stable")]]
    assert len(got) == len(want) == max(n // size, 1)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    # edison's previous order stays one setting away: plain shuffled runs, the short one kept
    plain = minibatch_indices(n, stage_of, size, np.random.default_rng(7))
    np.testing.assert_array_equal(np.concatenate(plain), perm)


class _SpyPolicy(torch.nn.Module):
    """evaluate() records the samples it is asked about."""

    def __init__(self):
        super().__init__()
        self.a = torch.nn.Parameter(torch.zeros(()))
        self.c = torch.nn.Parameter(torch.zeros(()))
        self.calls = []

    def actor_parameters(self):
        return [self.a]

    def critic_parameters(self):
        return [self.c]

    def evaluate(self, stage, obs, actions):
        self.calls.append(obs["id"].numpy().copy())
        k = obs["id"].shape[0]
        return self.a * torch.ones(k), torch.zeros(k), self.c * torch.ones(k)


def test_ppo_update_uses_the_stage_sorted_minibatches_and_clips_only_the_policy(monkeypatch):
    from edison.config import resolve
    from edison.core import ppo as ppo_mod
    from edison.core.trainer import build_optimizer, ppo_settings
    from edison.tasks.robots.task import Locomotion2DTask

    cfg = resolve(Locomotion2DTask().train_defaults, {}, ["minibatch=100", "epochs=2"])
    settings = ppo_settings(cfg)
    assert (settings.by_stage, settings.drop_partial, settings.clip_critic_grad) == (True, True, False)
    rng = np.random.default_rng(0)
    n = 1050
    stage_of = rng.choice(3, size=n, p=[0.05, 0.05, 0.9])
    index = np.zeros(n, np.int64)
    stages = {}
    for s, name in enumerate(T2A_STAGE_ORDER):
        ids = np.flatnonzero(stage_of == s)
        index[ids] = np.arange(ids.size)
        stages[name] = ppo_mod.StageBatch({"id": torch.as_tensor(ids)}, torch.zeros(ids.size))
    pol = _SpyPolicy()
    opt = build_optimizer(cfg, pol)
    clipped = []
    real_clip = torch.nn.utils.clip_grad_norm_

    def spy_clip(params, max_norm, *a, **k):
        params = list(params)
        clipped.append(([id(p) for p in params], max_norm))
        return real_clip(params, max_norm, *a, **k)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", spy_clip)
    batch = ppo_mod.PPOBatch(stages, stage_of, index, np.zeros(n), rng.normal(size=n), rng.normal(size=n), np.zeros(n))
    ppo_mod.ppo_update(pol, opt, batch, settings, np.random.default_rng(5))
    # the reference's index sets, epoch after epoch, from the same generator
    ref_rng = np.random.default_rng(5)
    want = []
    for _ in range(2):
        want += t2a_minibatches(ref_rng.permutation(n), stage_of, 100)
    assert len(want) == 2 * (n // 100)
    calls = iter(pol.calls)  # evaluate() runs once per stage present in a minibatch
    for mb in want:
        seen = np.concatenate([next(calls) for _ in np.unique(stage_of[mb])])
        np.testing.assert_array_equal(np.sort(seen), np.sort(mb))
    assert next(calls, None) is None
    # only the policy's gradient is clipped, at 40
    assert len(clipped) == len(want)
    assert all(ids == [id(pol.a)] and m == T2A_POLICY_GRAD_CLIP for ids, m in clipped)
    assert opt.param_groups[0]["eps"] == opt.param_groups[1]["eps"] == T2A_ADAM_EPS


def test_value_and_policy_loss_formulas_and_robot_settings():
    from edison.config import resolve
    from edison.core.ppo import ppo_loss
    from edison.tasks.robots.task import Locomotion2DTask

    cfg = resolve(Locomotion2DTask().train_defaults, {})
    assert (cfg.lr, cfg.critic_lr, cfg.clip, cfg.batch_size, cfg.minibatch, cfg.epochs) == (
        5e-5, 3e-4, 0.2, 50_000, 2048, 10)
    assert cfg.max_grad_norm == T2A_POLICY_GRAD_CLIP and cfg.clip_critic_grad is False
    assert cfg.adam_eps == T2A_ADAM_EPS and cfg.ent_coef == 0.0
    assert cfg.minibatch_by_stage is True and cfg.drop_partial_minibatch is True
    g = torch.Generator().manual_seed(0)
    logp, old = torch.randn(64, generator=g), torch.randn(64, generator=g)
    adv, value, ret, ent = (torch.randn(64, generator=g) for _ in range(4))
    loss, stats = ppo_loss(logp, old, adv, value, ret, ent, cfg.clip, cfg.vf_coef, cfg.ent_coef)
    ratio = torch.exp(logp - old)
    t2a_surr = -torch.min(ratio * adv, torch.clamp(ratio, 1.0 - 0.2, 1.0 + 0.2) * adv).mean()
    t2a_value = (value - ret).pow(2).mean()
    torch.testing.assert_close(stats.policy_loss, t2a_surr)
    torch.testing.assert_close(loss, t2a_surr + t2a_value)  # the summed loss: the two networks share nothing


# -- 11. the hidden setting ---------------------------------------------------------------------------------
# design_opt/cfg/hopper.yml:14-15,22-23,30-31  skel/control/attr_index_mlp hdims [128, 128] (every cfg)
# design_opt/cfg/hopper.yml:45  value_specs mlp [512, 256];  :46-48  value gnn hdims [64, 64, 64]
T2A_VALUE_MLP = (512, 256)


def test_hidden_setting_sizes_the_joint_specialised_mlps():
    from edison.config import resolve
    from edison.tasks.robots.task import Locomotion3DTask

    task = Locomotion3DTask()
    for overrides, want in (([], list(T2A_HDIMS)), (["hidden=[64, 32]"], [64, 32])):
        cfg = resolve(task.train_defaults, {}, overrides)
        assert cfg.hidden == want
        pol = task.make_policy(cfg.hidden, 0)
        for actor in pol.actors.values():
            widths = [w.shape[-1] for w in actor.head.weights]
            assert widths[:-1] == want and actor.head.weights[0].shape[1] == T2A_GNN_DIM
        linears = [m for m in pol.critic.mlp if isinstance(m, torch.nn.Linear)]
        assert tuple(m.out_features for m in linears[:-1]) == T2A_VALUE_MLP  # not the hidden setting
    with pytest.raises(ValueError, match="joint-specialised"):
        task.make_policy([], 0)
