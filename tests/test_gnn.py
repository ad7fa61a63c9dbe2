"""The graph policy: batching, masking, distributions, joint specialisation, checkpoints, PPO."""

from __future__ import annotations


import numpy as np
import pytest
import torch

from edison.core.ppo import PPOBatch, PPOSettings, StageBatch, ppo_update
from edison.models import gnn
from edison.models.gnn import GraphPolicy, GraphStack, RunningNorm, _gather_nodes, adjacency, build_graph

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # small tensors: one thread is fastest and steadiest

NODE_DIMS = {"skeleton": 9, "attribute": 9, "control": 18}
MAX_NODES = 8
STAGE_ONEHOT = {"skeleton": [1, 0, 0], "attribute": [0, 1, 0], "control": [0, 0, 1]}


def random_obs(rng: np.random.Generator, stage: str, sizes, width: int = MAX_NODES, feat: int | None = None,
               max_nodes: int = MAX_NODES) -> dict[str, np.ndarray]:
    """A batch of random trees of the given node counts, padded to ``width``."""
    feat = NODE_DIMS[stage] if feat is None else feat
    b = len(sizes)
    obs = {
        "nodes": np.zeros((b, width, feat), np.float32),
        "node_mask": np.zeros((b, width), bool),
        "parent": np.full((b, width), -1, np.int64),
        "slot": np.zeros((b, width), np.int64),
        "stage": np.tile(np.asarray(STAGE_ONEHOT[stage], np.float32), (b, 1)),
    }
    for i, n in enumerate(sizes):
        obs["node_mask"][i, :n] = True
        obs["nodes"][i, :n] = rng.normal(size=(n, feat)) * 2.0 + 0.5
        for j in range(1, n):
            obs["parent"][i, j] = rng.integers(0, j)
        obs["slot"][i, :n] = rng.permutation(max_nodes)[:n]
        obs["slot"][i, 0] = 0
    if stage == "skeleton":
        m = rng.random((b, width, 3)) < 0.6
        m[..., 0] = True  # the no-op is always allowed
        obs["action_mask"] = m & obs["node_mask"][..., None]
    elif stage == "attribute":
        obs["attr_mask"] = (rng.random((b, width, 5)) < 0.7) & obs["node_mask"][..., None]
    else:
        m = (rng.random((b, width)) < 0.8) & obs["node_mask"]
        m[:, 0] = False  # the root is not actuated
        obs["act_mask"] = m
    return obs


def random_actions(rng, stage, obs):
    b, n = obs["node_mask"].shape
    if stage == "skeleton":
        logits = np.where(obs["action_mask"], rng.random((b, n, 3)), -1.0)
        return logits.argmax(-1).astype(np.int64)
    shape = (b, n, 5) if stage == "attribute" else (b, n)
    return rng.normal(size=shape).astype(np.float32)


def tensors(obs):
    return {k: torch.as_tensor(v) for k, v in obs.items()}


def heads_of(policy, stage, obs):
    with torch.no_grad():
        return policy.heads(stage, tensors(obs) if isinstance(obs["nodes"], np.ndarray) else obs)


def take(obs, i, n):
    """Graph ``i`` alone, trimmed to its ``n`` nodes."""
    return {k: (v[i : i + 1, :n] if v.ndim >= 2 and k != "stage" else v[i : i + 1]) for k, v in obs.items()}


@pytest.fixture(scope="module")
def policy():
    pol = GraphPolicy(NODE_DIMS, MAX_NODES, seed=3)
    rng = np.random.default_rng(100)
    for stage in NODE_DIMS:  # non-trivial normalisation statistics
        pol.update_normalizers(stage, random_obs(rng, stage, rng.integers(1, MAX_NODES + 1, size=20)))
    return pol


SIZES = [1, 5, 8, 3, 2, 7]


@pytest.mark.parametrize("stage", list(NODE_DIMS))
def test_batched_forward_equals_single_graphs(policy, stage):
    rng = np.random.default_rng(1)
    obs = random_obs(rng, stage, SIZES)
    actions = random_actions(rng, stage, obs)
    heads = heads_of(policy, stage, tensors(obs))
    logp, ent, value = policy.evaluate(stage, tensors(obs), torch.as_tensor(actions))
    key = "logits" if stage == "skeleton" else "mean"
    assert heads[key].shape[:2] == (len(SIZES), MAX_NODES)
    for i, n in enumerate(SIZES):
        one = take(obs, i, n)
        h1 = heads_of(policy, stage, tensors(one))
        torch.testing.assert_close(h1[key][0], heads[key][i, :n], rtol=0, atol=1e-5)
        torch.testing.assert_close(h1["value"][0], heads["value"][i], rtol=0, atol=1e-5)
        lp1, ent1, v1 = policy.evaluate(stage, tensors(one), torch.as_tensor(actions[i : i + 1, :n]))
        torch.testing.assert_close(lp1[0], logp[i], rtol=0, atol=1e-5)
        torch.testing.assert_close(ent1[0], ent[i], rtol=0, atol=1e-5)
        torch.testing.assert_close(v1[0], value[i], rtol=0, atol=1e-5)
    # act (numpy) agrees with evaluate on its own actions, and value() with the critic
    a, lp_act = policy.act(stage, obs, False, torch.Generator().manual_seed(0))
    lp_ev, _, _ = policy.evaluate(stage, tensors(obs), torch.as_tensor(a))
    np.testing.assert_allclose(lp_act, lp_ev.detach().numpy(), atol=1e-5)
    v = policy.value(stage, obs)
    np.testing.assert_allclose(v, value.detach().numpy(), atol=1e-6)
    assert lp_act.dtype == np.float64 and v.dtype == np.float64 and lp_act.shape == v.shape == (len(SIZES),)


def test_graph_edges_and_receptive_field(policy):
    """Edges run both ways: information reaches the root from 3 hops (3 layers), not from 4."""
    obs = random_obs(np.random.default_rng(2), "control", [6])
    obs["parent"][0, :6] = [-1, 0, 1, 2, 3, 4]  # a chain: node k is k hops from the root
    g = build_graph(obs)
    body = g.valid.tolist()  # nodes are numbered by slot: node i is body valid[i] of the one graph
    edges = {(body[a], body[b]) for a, b in g.edge_index.T.tolist()}
    assert edges == {(k, k - 1) for k in range(1, 6)} | {(k - 1, k) for k in range(1, 6)}
    base = heads_of(policy, "control", obs)
    for node, reaches in [(3, True), (4, False), (5, False)]:
        changed = {k: v.copy() for k, v in obs.items()}
        changed["nodes"][0, node] += 3.0
        h = heads_of(policy, "control", changed)
        assert (h["value"] != base["value"]).item() == reaches  # value read at the root
        assert (h["mean"][0, 0] != base["mean"][0, 0]).item() == reaches  # root's output
    changed = {k: v.copy() for k, v in obs.items()}
    changed["nodes"][0, 0] += 3.0  # the root reaches down the chain too
    assert (heads_of(policy, "control", changed)["mean"][0, 3] != base["mean"][0, 3]).item()


@pytest.mark.parametrize("stage", list(NODE_DIMS))
def test_padding_and_masked_entries_change_nothing(policy, stage):
    rng = np.random.default_rng(3)
    obs = random_obs(rng, stage, [2, 8, 4])
    actions = random_actions(rng, stage, obs)
    pad = ~obs["node_mask"]
    dirty = {k: v.copy() for k, v in obs.items()}
    dirty["nodes"][pad] = np.nan
    dirty["parent"][pad] = 1
    dirty["slot"][pad] = 5
    dirty_actions = actions.copy()
    if stage == "skeleton":
        dirty_actions[pad] = 2
    elif stage == "attribute":
        dirty_actions[~obs["attr_mask"]] = np.nan
    else:
        dirty_actions[~obs["act_mask"]] = np.nan
    clean = policy.evaluate(stage, tensors(obs), torch.as_tensor(actions))
    p = GraphPolicy(NODE_DIMS, MAX_NODES, seed=3)
    p.load_state_dict(policy.state_dict())
    out = p.evaluate(stage, tensors(dirty), torch.as_tensor(dirty_actions))
    for a, b in zip(clean, out):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    # gradients stay finite with NaN in ignored entries
    (out[0].sum() + out[1].sum() + out[2].sum()).backward()
    assert all(torch.isfinite(q.grad).all() for q in p.parameters() if q.grad is not None)
    # normalisation statistics only see valid nodes
    p.update_normalizers(stage, dirty)
    q = GraphPolicy(NODE_DIMS, MAX_NODES, seed=3)
    q.load_state_dict(policy.state_dict())
    q.update_normalizers(stage, obs)
    for (k, a), b in zip(p.state_dict().items(), q.state_dict().values()):
        assert torch.equal(a, b), k


def test_log_probs_and_entropy_match_torch_distributions(policy):
    gen = torch.Generator().manual_seed(7)
    rng = np.random.default_rng(4)
    for stage in NODE_DIMS:
        obs = random_obs(rng, stage, [3, 8, 1, 6])
        a, lp = policy.act(stage, obs, False, gen)
        heads = heads_of(policy, stage, obs)
        m = obs["node_mask"]
        if stage == "skeleton":
            assert a.dtype == np.int64 and a.shape == m.shape
            logits = heads["logits"][torch.as_tensor(m)]
            dist = torch.distributions.Categorical(logits=logits)
            at = torch.as_tensor(a[m])
            per_node_lp, per_node_ent = dist.log_prob(at), dist.entropy()
        else:
            cm = obs["attr_mask"] if stage == "attribute" else obs["act_mask"]
            assert a.dtype == np.float32 and a.shape == cm.shape
            assert np.all(a[~cm] == 0.0)
            std = heads["log_std"].exp().expand_as(heads["mean"])
            dist = torch.distributions.Normal(heads["mean"], std)
            at = torch.as_tensor(a)
            keep = torch.as_tensor(cm)
            per = torch.where(keep, dist.log_prob(at), torch.zeros(()))
            per_e = torch.where(keep, dist.entropy(), torch.zeros(()))
            if stage == "attribute":
                per, per_e = per.sum(-1), per_e.sum(-1)
            per_node_lp, per_node_ent = per[torch.as_tensor(m)], per_e[torch.as_tensor(m)]
        graph_of = np.nonzero(m)[0]
        want_lp = np.bincount(graph_of, per_node_lp.detach().numpy().astype(np.float64), minlength=len(m))
        want_ent = np.bincount(graph_of, per_node_ent.detach().numpy().astype(np.float64), minlength=len(m))
        np.testing.assert_allclose(lp, want_lp, rtol=1e-5, atol=1e-5)
        lp_ev, ent_ev, _ = policy.evaluate(stage, tensors(obs), torch.as_tensor(a))
        np.testing.assert_allclose(lp_ev.detach().numpy(), want_lp, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ent_ev.detach().numpy(), want_ent, rtol=1e-5, atol=1e-5)


def test_masked_skeleton_actions_never_sampled_and_gaussian_scale():
    pol = GraphPolicy(NODE_DIMS, MAX_NODES, seed=0)
    with torch.no_grad():  # sharpen the logits so forbidden choices would often win
        pol.actors["skeleton"].head.weights[-1].mul_(300.0)
    rng = np.random.default_rng(5)
    obs = random_obs(rng, "skeleton", rng.integers(1, MAX_NODES + 1, size=200))
    gen = torch.Generator().manual_seed(0)
    a, _ = pol.act("skeleton", obs, False, gen)
    m = obs["node_mask"]
    assert np.all(a[~m] == 0)
    chosen = np.take_along_axis(obs["action_mask"], a[..., None], -1)[..., 0]
    assert np.all(chosen[m])
    assert len(np.unique(a[m])) == 3  # every choice is drawn somewhere
    free = dict(obs, action_mask=np.ones_like(obs["action_mask"]))
    best = heads_of(pol, "skeleton", free)["logits"].argmax(-1).numpy()
    forbidden_best = ~np.take_along_axis(obs["action_mask"], best[..., None], -1)[..., 0] & m
    assert forbidden_best.mean() > 0.1  # without the mask, forbidden choices would be drawn often
    # Gaussian stages: samples spread with exp(log_std) around the mean
    obs_c = random_obs(rng, "control", [MAX_NODES] * 200)
    mean = heads_of(pol, "control", obs_c)["mean"].numpy()
    a_c, _ = pol.act("control", obs_c, False, gen)
    z = (a_c - mean)[obs_c["act_mask"]]
    assert abs(z.std() - 1.0) < 0.05 and abs(z.mean()) < 0.05
    obs_a = random_obs(rng, "attribute", [MAX_NODES] * 100)
    a_a, _ = pol.act("attribute", obs_a, False, gen)
    z = (a_a - heads_of(pol, "attribute", obs_a)["mean"].numpy())[obs_a["attr_mask"]]
    assert abs(z.std() - np.exp(-2.3)) < 0.01


def test_joint_specialisation_by_slot():
    pol = GraphPolicy(NODE_DIMS, MAX_NODES, seed=1)
    rng = np.random.default_rng(6)
    for stage in NODE_DIMS:
        obs = random_obs(rng, stage, [3])
        obs["parent"][0, :3] = [-1, 0, 0]  # two leaf children of the root
        obs["nodes"][0, 2] = obs["nodes"][0, 1]  # identical features and neighbourhoods
        if stage == "skeleton":
            obs["action_mask"][0, :3] = True
        key = "logits" if stage == "skeleton" else "mean"
        obs["slot"][0, :3] = [0, 3, 5]
        out = heads_of(pol, stage, obs)[key][0]
        assert (out[1] - out[2]).abs().max() > 1e-4
        obs["slot"][0, :3] = [0, 4, 4]
        out = heads_of(pol, stage, obs)[key][0]
        torch.testing.assert_close(out[1], out[2], rtol=0, atol=1e-6)  # equal up to float rounding


def test_deterministic_is_the_mode_and_sampling_is_seeded(policy):
    rng = np.random.default_rng(8)
    for stage in NODE_DIMS:
        obs = random_obs(rng, stage, [4, 8, 2])
        heads = heads_of(policy, stage, obs)
        a, lp = policy.act(stage, obs, True, None)
        m = obs["node_mask"]
        if stage == "skeleton":
            want = heads["logits"].argmax(-1).numpy()
            np.testing.assert_array_equal(a[m], want[m])
        else:
            cm = obs["attr_mask"] if stage == "attribute" else obs["act_mask"]
            want = np.where(cm, heads["mean"].numpy(), 0.0)
            # act() computes only the counted nodes' outputs, heads() all: equal up to rounding
            np.testing.assert_allclose(a, want.astype(np.float32), rtol=0, atol=1e-7)
            assert (a[~cm] == 0).all()
        state = torch.random.get_rng_state()
        s1 = policy.act(stage, obs, False, torch.Generator().manual_seed(11))
        s2 = policy.act(stage, obs, False, torch.Generator().manual_seed(11))
        s3 = policy.act(stage, obs, False, torch.Generator().manual_seed(12))
        assert torch.equal(state, torch.random.get_rng_state())  # no global random state used
        for x, y in zip(s1, s2):
            np.testing.assert_array_equal(x, y)
        assert not np.array_equal(s1[0], s3[0])
    with pytest.raises(ValueError):
        policy.act("control", obs, False, None)


def test_init_is_seeded_and_leaves_global_rng_alone():
    state = torch.random.get_rng_state()
    a, b, c = GraphPolicy(NODE_DIMS, MAX_NODES, seed=4), GraphPolicy(NODE_DIMS, MAX_NODES, seed=4), \
        GraphPolicy(NODE_DIMS, MAX_NODES, seed=5)
    assert torch.equal(state, torch.random.get_rng_state())
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert not all(torch.equal(x, y) for x, y in zip(a.parameters(), c.parameters()))
    assert all(p.dtype == torch.float32 for p in a.parameters())
    assert torch.equal(a.log_std["control"], torch.zeros(1))
    assert torch.allclose(a.log_std["attribute"], torch.full((5,), -2.3))
    head = a.actors["control"].head
    assert torch.equal(head.biases[-1], torch.zeros_like(head.biases[-1]))
    assert head.weights[-1].abs().max() < 0.1 / np.sqrt(128 * 1) + 1e-6  # kaiming bound, fan-in out x in, scaled by 0.1


def test_running_norm_merges_batches_exactly():
    rng = np.random.default_rng(9)
    x = torch.as_tensor(rng.normal(3.0, 2.0, size=(500, 4)).astype(np.float32))
    norm = RunningNorm(4)
    for part in (x[:1], x[1:120], x[120:121], x[121:]):
        norm.update(part)
    xd = x.double()
    torch.testing.assert_close(norm.mean, xd.mean(0), rtol=0, atol=1e-10)
    torch.testing.assert_close(norm.var, xd.var(0, unbiased=False), rtol=0, atol=1e-10)
    assert norm.count.item() == 500
    y = norm(torch.tensor([[1e6, -1e6, 3.0, 3.0]]))
    assert y[0, 0] == 5.0 and y[0, 1] == -5.0 and y.dtype == torch.float32


def test_state_dict_round_trip_reproduces_outputs(policy):
    keys = policy.state_dict().keys()
    assert {"critic.norm.count", "critic.norm.mean", "actors.control.norm.var", "log_std.attribute"} <= set(keys)
    assert policy.actors["control"].norm.count.item() > 0
    other = GraphPolicy(NODE_DIMS, MAX_NODES, seed=99)
    other.load_state_dict(policy.state_dict())
    rng = np.random.default_rng(10)
    for stage in NODE_DIMS:
        obs = random_obs(rng, stage, [5, 1, 8])
        for x, y in zip(policy.act(stage, obs, False, torch.Generator().manual_seed(1)),
                        other.act(stage, obs, False, torch.Generator().manual_seed(1))):
            np.testing.assert_array_equal(x, y)
    # resuming continues identically: the same update on both keeps them equal
    obs = random_obs(rng, "control", [3, 8])
    fresh = GraphPolicy(NODE_DIMS, MAX_NODES, seed=99)
    fresh.load_state_dict(policy.state_dict())
    fresh.update_normalizers("control", obs)
    other.update_normalizers("control", obs)
    for (k, x), y in zip(fresh.state_dict().items(), other.state_dict().values()):
        assert torch.equal(x, y), k
    assert not torch.equal(fresh.critic.norm.mean, policy.critic.norm.mean)


def _params(ps):
    return [p.detach().clone() for p in ps]


def test_policy_loss_moves_only_actors_and_value_loss_only_critic():
    pol = GraphPolicy(NODE_DIMS, MAX_NODES, seed=2)
    opt = torch.optim.Adam([{"params": pol.actor_parameters(), "lr": 1e-3},
                            {"params": pol.critic_parameters(), "lr": 1e-3}])
    assert len(pol.actor_parameters()) + len(pol.critic_parameters()) == len(list(pol.parameters()))
    rng = np.random.default_rng(11)
    gen = torch.Generator().manual_seed(3)
    for stage in NODE_DIMS:
        obs = random_obs(rng, stage, rng.integers(1, MAX_NODES + 1, size=16))
        actions, old_lp = pol.act(stage, obs, False, gen)
        adv = torch.as_tensor(rng.normal(size=16), dtype=torch.float32)
        actor0, critic0 = _params(pol.actor_parameters()), _params(pol.critic_parameters())
        lp, ent, value = pol.evaluate(stage, tensors(obs), torch.as_tensor(actions))
        ratio = torch.exp(lp - torch.as_tensor(old_lp, dtype=torch.float32))
        torch.testing.assert_close(ratio, torch.ones_like(ratio), rtol=0, atol=1e-5)
        loss = -torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean() - 0.01 * ent.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        assert all(p.grad is None for p in pol.critic_parameters())
        opt.step()
        moved = [not torch.equal(a, p) for a, p in zip(actor0, pol.actor_parameters())]
        stage_params = set(map(id, pol.actors[stage].parameters()))
        assert all(m for m, p in zip(moved, pol.actor_parameters()) if id(p) in stage_params and p.grad is not None)
        assert any(moved)
        own = stage_params | ({id(pol.log_std[stage])} if stage in pol.log_std else set())
        other = set(map(id, pol.actor_parameters())) - own
        assert all(not m for m, p in zip(moved, pol.actor_parameters()) if id(p) in other)  # no shared weights
        assert all(torch.equal(a, p) for a, p in zip(critic0, pol.critic_parameters()))
        # and the value loss alone moves only the critic
        actor0, critic0 = _params(pol.actor_parameters()), _params(pol.critic_parameters())
        _, _, value = pol.evaluate(stage, tensors(obs), torch.as_tensor(actions))
        opt.zero_grad(set_to_none=True)
        (value - 1.0).pow(2).mean().backward()
        opt.step()
        assert all(torch.equal(a, p) for a, p in zip(actor0, pol.actor_parameters()))
        assert not all(torch.equal(a, p) for a, p in zip(critic0, pol.critic_parameters()))


def test_ppo_update_over_all_three_stages():
    pol = GraphPolicy(NODE_DIMS, MAX_NODES, seed=5)
    opt = torch.optim.Adam([{"params": pol.actor_parameters(), "lr": 5e-5},
                            {"params": pol.critic_parameters(), "lr": 3e-4}], eps=1e-5)
    rng = np.random.default_rng(12)
    gen = torch.Generator().manual_seed(0)
    stages, logps, values, stage_of, index = {}, [], [], [], []
    for s, stage in enumerate(NODE_DIMS):
        obs = random_obs(rng, stage, rng.integers(1, MAX_NODES + 1, size=24))
        a, lp = pol.act(stage, obs, False, gen)
        v = pol.value(stage, obs)
        stages[stage] = StageBatch(tensors(obs), torch.as_tensor(a))
        logps.append(lp), values.append(v)
        stage_of += [s] * 24
        index += list(range(24))
    values = np.concatenate(values)
    returns = values + rng.normal(size=values.shape)
    before = _params(pol.parameters())
    batch = PPOBatch(stages, np.array(stage_of), np.array(index), np.concatenate(logps), returns - values, returns,
                     values)
    out = ppo_update(pol, opt, batch, PPOSettings(2, 32, 0.2, 0.5, 0.01, 40.0), rng)
    assert out["minibatches"] == 6.0
    assert all(np.isfinite(v) for k, v in out.items() if k != "explained_variance")
    assert abs(out["approx_kl"]) < 0.1
    assert all(not torch.equal(a, p) for a, p in zip(before, pol.parameters()) if p.grad is not None)


def test_ppo_update_in_threads_equals_the_whole_minibatch_and_is_the_same_every_time():
    """With ``shards`` > 1 each minibatch's gradient is computed in threads over parts of it and
    summed: the update equals the unsharded one up to float rounding, is identical from run to
    run (the parts are summed in order, whichever thread finishes first), and a policy that does
    not declare a thread-safe ``evaluate`` is updated whole."""
    rng = np.random.default_rng(21)
    gen = torch.Generator().manual_seed(1)
    pol0 = GraphPolicy(NODE_DIMS, MAX_NODES, seed=6)
    stages, logps, values, stage_of, index = {}, [], [], [], []
    for s, stage in enumerate(NODE_DIMS):
        obs = random_obs(rng, stage, rng.integers(1, MAX_NODES + 1, size=40))
        a, lp = pol0.act(stage, obs, False, gen)
        stages[stage] = StageBatch(tensors(obs), torch.as_tensor(a))
        logps.append(lp), values.append(pol0.value(stage, obs))
        stage_of += [s] * 40
        index += list(range(40))
    values = np.concatenate(values)
    returns = values + rng.normal(size=values.shape)
    batch = PPOBatch(stages, np.array(stage_of), np.array(index), np.concatenate(logps), returns - values, returns,
                     values)

    def update(shards: int, parallel: bool = True):
        pol = GraphPolicy(NODE_DIMS, MAX_NODES, seed=6)
        pol.parallel_evaluate = parallel
        opt = torch.optim.Adam([{"params": pol.actor_parameters(), "lr": 1e-3},
                                {"params": pol.critic_parameters(), "lr": 1e-3}], eps=1e-5)
        settings = PPOSettings(2, 64, 0.2, 0.5, 0.01, 0.5, shards=shards, shard_min=8)
        out = ppo_update(pol, opt, batch, settings, np.random.default_rng(3))
        return out, [p.detach().clone() for p in pol.parameters()]

    whole, p_whole = update(1)
    three, p_three = update(3)
    again, p_again = update(3)
    assert whole["minibatches"] == three["minibatches"] == 4.0
    assert all(torch.equal(a, b) for a, b in zip(p_three, p_again)) and three == again
    assert not all(torch.equal(a, b) for a, b in zip(p_whole, p_three))  # the threads did run
    for a, b in zip(p_whole, p_three):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    for k in whole:
        assert three[k] == pytest.approx(whole[k], rel=1e-4, abs=1e-6), k
    serial, p_serial = update(3, parallel=False)
    assert serial == whole and all(torch.equal(a, b) for a, b in zip(p_whole, p_serial))


def test_malformed_graphs_are_rejected(policy):
    obs = random_obs(np.random.default_rng(14), "control", [3, 2])
    for key, where, value in [("node_mask", (1, 0), False), ("parent", (0, 2), 5), ("parent", (1, 1), 4),
                              ("parent", (0, 1), MAX_NODES + 1), ("slot", (0, 1), MAX_NODES), ("slot", (0, 2), -1)]:
        bad = {k: v.copy() for k, v in obs.items()}
        bad[key][where] = value
        with pytest.raises(ValueError):
            policy.act("control", bad, True, None)
    with pytest.raises(ValueError):
        policy.value("attribute", obs)  # 18 features where the attribute stage expects 9


def test_graph_stack_equals_torch_geometric_graphconv(policy):
    """The fused neighbour sum, with the input Linear folded into the first layer's matmul,
    computes what the Linear and the GraphConv modules compute, values and gradients."""
    obs = random_obs(np.random.default_rng(5), "control", [1, 3, 8, 5, 2])
    g = build_graph(obs)
    for stack in (policy.critic.gnn, policy.actors["control"].gnn, policy.actors["skeleton"].gnn):
        x = torch.randn(g.valid.numel(), stack.pre.in_features, generator=torch.Generator().manual_seed(0))
        assert_same_values_and_grads(stack, stack(x, g.edge_index), stack.forward_pyg(x, g.edge_index))


def test_sparse_neighbour_sum_equals_the_edge_list_and_torch_geometric(policy, monkeypatch):
    """Large batches sum neighbours with one sparse matmul over the batch's adjacency, with the
    two linear maps as two matmuls: the same values and gradients as torch_geometric's
    GraphConv, every node or some, and the same adjacency as the edge list."""
    obs = random_obs(np.random.default_rng(8), "control", [1, 3, 8, 5, 2, 7])
    g = build_graph(obs)
    assert g.adj is None  # 26 nodes: below ADJACENCY_MIN_NODES
    m = g.valid.numel()
    adj = adjacency(g.edge_index, m)
    dense = torch.zeros(m, m)
    dense[g.edge_index[1], g.edge_index[0]] = 1.0
    assert torch.equal(adj.to_dense(), dense) and torch.equal(dense, dense.t())
    monkeypatch.setattr(GraphStack, "partial_min_nodes", 0)  # with `at`, the last layer at those nodes only
    gen = torch.Generator().manual_seed(3)
    at = torch.tensor([4, 0, 17, 9, 10])
    for stack in (policy.critic.gnn, policy.actors["control"].gnn, GraphStack(7, 16, 1)):
        for conv in stack.convs:  # non-zero biases, so that each one's place is checked
            torch.nn.init.normal_(conv.lin_rel.bias, generator=gen)
        x = torch.randn(m, stack.pre.in_features, generator=gen)
        assert_same_values_and_grads(stack, stack(x, g.edge_index, adj=adj), stack.forward_pyg(x, g.edge_index))
        assert_same_values_and_grads(stack, stack(x, g.edge_index, at=at, adj=adj),
                                     stack.forward_pyg(x, g.edge_index)[at])


def test_a_large_batch_evaluates_as_a_small_one_would(policy, monkeypatch):
    """evaluate() on a batch above ADJACENCY_MIN_NODES (the sparse path) gives the
    log-probabilities, entropies, values and gradients of the edge-list path."""
    rng = np.random.default_rng(9)
    obs = random_obs(rng, "control", np.clip(rng.poisson(7, size=200), 2, MAX_NODES))
    actions = torch.as_tensor(random_actions(rng, "control", obs))
    t = tensors(obs)
    assert build_graph(t).adj is not None and build_graph(t, layers=False).adj is None
    results = []
    for min_nodes in (gnn.ADJACENCY_MIN_NODES, 10**9):
        monkeypatch.setattr(gnn, "ADJACENCY_MIN_NODES", min_nodes)
        policy.zero_grad()
        lp, ent, v = policy.evaluate("control", t, actions)
        (lp.sum() + v.square().sum() + ent.sum()).backward()
        results.append((lp.detach(), ent.detach(), v.detach(),
                        [p.grad.clone() for p in policy.parameters() if p.grad is not None]))
    (lp1, e1, v1, g1), (lp2, e2, v2, g2) = results
    torch.testing.assert_close(lp1, lp2, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(e1, e2, rtol=0, atol=0)
    torch.testing.assert_close(v1, v2, rtol=1e-5, atol=1e-6)
    assert len(g1) == len(g2) > 0
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    policy.zero_grad()


def _scale(t: torch.Tensor) -> float:
    return max(1.0, float(t.detach().abs().max())) if t.numel() else 1.0


def assert_same_values_and_grads(module, out, ref):
    """``out`` equals ``ref`` and so do the gradients they give ``module``'s parameters, up to
    float32 rounding: absolute differences are measured against each tensor's largest entry (a
    gradient entry near zero is a sum of terms as large as the others, rounded as they are)."""
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6 * _scale(ref))
    grads = []
    for y in (out, ref):
        module.zero_grad()
        y.square().sum().backward(retain_graph=True)
        grads.append([p.grad.clone() for p in module.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6 * _scale(b))


@pytest.fixture
def partial_always(monkeypatch):
    """Select nodes however small the batch (by default only batches of >= 1024 nodes do)."""
    monkeypatch.setattr(GraphStack, "partial_min_nodes", 0)


def test_graph_stack_at_some_nodes_equals_all_nodes_then_rows(policy, partial_always):
    """Computing the last layer only at some nodes (the critic's roots, the motorised bodies)
    gives those rows of the full computation, values and gradients."""
    obs = random_obs(np.random.default_rng(6), "control", [1, 3, 8, 5, 2])
    g = build_graph(obs)
    stack = policy.actors["control"].gnn
    x = torch.randn(g.valid.numel(), stack.pre.in_features, generator=torch.Generator().manual_seed(1))
    for at in (g.root, torch.tensor([4, 0, 17, 9, 10]), torch.arange(g.valid.numel()), torch.tensor([], dtype=torch.long)):
        part = stack(x, g.edge_index, at=at)
        assert part.shape == (at.numel(), stack.dim)
        assert_same_values_and_grads(stack, part, stack(x, g.edge_index)[at])
    one = GraphStack(7, 16, 1)  # a single layer: the input Linear runs before the partial layer
    torch.nn.init.normal_(one.convs[0].lin_rel.bias)
    x = torch.randn(g.valid.numel(), 7, generator=torch.Generator().manual_seed(2))
    for at in (g.root, torch.tensor([4, 0, 17, 9, 10])):
        assert_same_values_and_grads(one, one(x, g.edge_index, at=at), one.forward_pyg(x, g.edge_index)[at])


def test_counted_only_evaluation_equals_the_full_forward(policy, partial_always):
    """evaluate() runs the control actor on the motorised nodes alone; its log-probabilities,
    gradients and values equal those computed from every node's output."""
    rng = np.random.default_rng(7)
    obs = random_obs(rng, "control", [4, 8, 2, 6, 1])
    actions = torch.as_tensor(random_actions(rng, "control", obs))
    t = tensors(obs)
    results = []
    for counted_only in (True, False):
        policy.zero_grad()
        g, out, mask, value = policy._forward("control", t, counted_only=counted_only)
        if counted_only:
            assert (out[~mask] == 0).all()
        lp, ent = policy._log_prob_entropy("control", mask, g, out, _gather_nodes(actions, g))
        (lp.sum() + value.sum()).backward()
        results.append((lp.detach(), ent.detach(), value.detach(),
                        [p.grad.clone() for p in policy.actor_parameters() + policy.critic_parameters()
                         if p.grad is not None]))
    (lp1, e1, v1, g1), (lp2, e2, v2, g2) = results
    torch.testing.assert_close(lp1, lp2, rtol=0, atol=1e-5)
    torch.testing.assert_close(e1, e2, rtol=0, atol=0)
    torch.testing.assert_close(v1, v2, rtol=0, atol=0)
    assert len(g1) == len(g2)
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    policy.zero_grad()


def test_nodes_are_numbered_by_slot_and_cover_every_valid_body():
    """build_graph numbers nodes by slot (stable), which the joint-specialised layers rely on."""
    obs = random_obs(np.random.default_rng(5), "control", [3, 8, 1, 5, 8])
    g = build_graph(obs)
    flat_slot = obs["slot"].reshape(-1)
    assert sorted(g.valid.tolist()) == np.flatnonzero(obs["node_mask"].reshape(-1)).tolist()
    assert g.slot.tolist() == flat_slot[g.valid.numpy()].tolist() == sorted(g.slot.tolist())
    for a, b in zip(g.valid.tolist(), g.valid.tolist()[1:]):  # stable: within a slot, graph order
        assert flat_slot[a] < flat_slot[b] or a < b
    assert (g.valid[g.root] == torch.arange(5) * MAX_NODES).all()
    assert g.batch.tolist() == (g.valid // MAX_NODES).tolist()
    from edison.models.gnn import SlotRuns
    with pytest.raises(ValueError, match="sorted by slot"):
        SlotRuns.of(torch.tensor([0, 2, 1]))
