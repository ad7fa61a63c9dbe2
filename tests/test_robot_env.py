"""Robot tasks: the control env (observations, rewards, episode ends, failures) and the task."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from edison.config import resolve
from edison.core.task import DesignError, task_stages
from edison.tasks.robots import body as rb
from edison.tasks.robots import mjcf
from edison.tasks.robots import render as robot_render
from edison.tasks.robots.env import RobotEnv, sim_width
from edison.tasks.robots.specs import SPECS
from edison.tasks.robots.task import (
    GapCrosserTask,
    Locomotion2DTask,
    Locomotion3DTask,
    RobotTask,
    SwimmerTask,
    draw_robot,
)

NAMES = ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]
S_WIDTH = {"swimmer": 4, "locomotion2d": 5, "locomotion3d": 13, "gapcrosser": 6}
N_NODES = {"swimmer": 14, "locomotion2d": 14, "locomotion3d": 29, "gapcrosser": 14}
CLIP = 10.0


def grown(name: str, seed: int = 0, attr_scale: float = 0.4) -> rb.Robot:
    """A robot grown by random allowed skeleton actions (adds favoured) and random attributes."""
    rng = np.random.default_rng(seed)
    r = rb.seed_robot(name)
    for _ in range(5):
        m = rb.skeleton_mask(r)
        a = np.where(m[:, rb.ADD] & (rng.random(r.n_bodies) < 0.7), rb.ADD, rb.NOOP)
        a = np.where(m[:, rb.REMOVE] & (rng.random(r.n_bodies) < 0.1), rb.REMOVE, a)
        r = rb.apply_skeleton(r, a)
    return rb.apply_attributes(r, rng.normal(0.0, attr_scale, (r.n_bodies, 5)))


def full_down(name: str) -> rb.Robot:
    """Every body adds at every step: copies stacked along the seed's limbs."""
    r = rb.seed_robot(name)
    for _ in range(5):
        r = rb.apply_skeleton(r, rb.skeleton_mask(r)[:, rb.ADD].astype(np.int64))
    return r


def reset_env(env: RobotEnv, designs, seeds=None) -> np.ndarray:
    slots = np.arange(len(designs))
    env.reset(slots, list(designs), list(range(len(designs))) if seeds is None else list(seeds))
    return slots


def random_actions(rng, b, n) -> np.ndarray:
    return rng.uniform(-1.5, 1.5, (b, n)).astype(np.float32)  # beyond [-1, 1]: the env clips


def expected_sim(name: str, model: mujoco.MjModel, data: mujoco.MjData, n: int) -> np.ndarray:
    """The simulation features of the contract, computed from the joints' names."""
    spec = SPECS[name]
    q, v = data.qpos, np.clip(data.qvel, -CLIP, CLIP)
    S = S_WIDTH[name]
    out = np.zeros((n, S))
    hinge = [(model.joint(f"j{i}").qposadr[0], model.joint(f"j{i}").dofadr[0]) for i in range(1, n)]
    if spec.plane == "xz":
        o = 0
        if spec.phase_period is not None:  # the phase leads every body's features
            out[:, 0] = q[0] / 3.2 - int(q[0] / 3.2)  # Transform2Act: negative behind x = 0
            o = 1
        out[0, o : o + 5] = [q[2], q[1], v[2], v[1], v[0]]
        for i, (qa, va) in enumerate(hinge, start=1):
            out[i, o], out[i, o + 2] = q[qa], v[va]
    elif spec.plane == "xy":
        out[0] = [q[2], v[0], v[1], v[2]]
        for i, (qa, va) in enumerate(hinge, start=1):
            out[i, 0], out[i, 1] = q[qa], v[va]
    else:
        out[0, :11] = np.concatenate([[q[2]], q[3:7], v[0:6]])
        for i, (qa, va) in enumerate(hinge, start=1):
            out[i, 11], out[i, 12] = q[qa], v[va]
    return out


@pytest.fixture(autouse=True)
def quiet_mujoco(caplog, tmp_path, monkeypatch):
    """The env routes MuJoCo's warnings to the ``edison.robots`` logger: collect them there, and
    run in an empty folder to check that no ./MUJOCO_LOG.TXT appears."""
    import logging

    caplog.set_level(logging.DEBUG, logger="edison.robots")
    monkeypatch.chdir(tmp_path)

    class Messages:
        def __iter__(self):
            return iter([r.getMessage() for r in caplog.records if r.name == "edison.robots"])

    yield Messages()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# -- observations -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_control_observation_contract(name):
    task = RobotTask(name)
    N, S = N_NODES[name], S_WIDTH[name]
    assert task.max_nodes == N and sim_width(name) == S
    assert task.node_dims == {"skeleton": 9, "attribute": 9, "control": 4 + S + 5}
    designs = [task.null_design(), grown(name, 1), grown(name, 2), full_down(name)]
    env = task.make_control_env(len(designs))
    slots = reset_env(env, designs)
    rng = np.random.default_rng(0)
    running = np.ones(len(slots), dtype=bool)
    for t in range(3):  # at reset and after steps (velocities non-trivial; ended slots stay observable)
        if t and running.any():
            live = slots[running]
            r = env.step(live, random_actions(rng, live.size, N))
            running[live[r.terminated | r.truncated]] = False
        obs = env.observe(slots)
        assert set(obs) == {"nodes", "node_mask", "parent", "slot", "stage", "act_mask"}
        assert obs["nodes"].shape == (4, N, 4 + S + 5) and obs["nodes"].dtype == np.float32
        assert obs["stage"].dtype == np.float32 and (obs["stage"] == [0, 0, 1]).all()
        for b, r in enumerate(designs):
            n = r.n_bodies
            assert (obs["node_mask"][b] == (np.arange(N) < n)).all()
            assert (obs["act_mask"][b] == ((np.arange(N) < n) & (np.arange(N) > 0))).all()
            parent = obs["parent"][b]
            assert parent[0] == -1 and (parent[n:] == -1).all()
            e = rb.edges(r)
            assert sorted(zip(range(1, n), parent[1:n])) == sorted(zip(e[0, ::2], e[1, ::2]))
            assert (obs["slot"][b, :n] == rb.body_slots(r)).all() and (obs["slot"][b, n:] == 0).all()
            nodes = obs["nodes"][b]
            assert (nodes[n:] == 0).all()
            design = rb.node_features_design(r)
            np.testing.assert_array_equal(nodes[:n, :4], design[:, :4])
            np.testing.assert_array_equal(nodes[:n, 4 + S :], design[:, 4:])
            model, data = env.slot_data(b)
            np.testing.assert_allclose(nodes[:n, 4 : 4 + S], expected_sim(name, model, data, n), atol=1e-5)
            assert np.abs(nodes[:n, 4 : 4 + S]).max() < 1e3


def test_root_position_never_observed():
    for name in NAMES:
        env = RobotEnv(name, 1)
        env.reset([0], [rb.seed_robot(name)], [0])
        before = env.observe([0])["nodes"]
        model, data = env.slot_data(0)
        env._state[0, 1] += 0.37  # shift the root's x in the stored state only
        if SPECS[name].plane != "xz":
            env._state[0, 2] += 0.41  # and y
        after = env.observe([0])["nodes"]
        changed = np.argwhere(before != after)
        if name == "gapcrosser":  # only the phase moves, on every body
            n = env.observe([0])["node_mask"].sum()
            assert {tuple(c) for c in changed} == {(0, i, 4) for i in range(n)}
        else:
            assert changed.size == 0, name


# -- rewards ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_rewards_are_the_sum_of_named_terms(name):
    spec = SPECS[name]
    task = RobotTask(name, max_episode_steps=60)
    designs = [task.null_design(), grown(name, 3), grown(name, 4)]
    env = task.make_control_env(len(designs))
    slots = reset_env(env, designs)
    rng = np.random.default_rng(1)
    N = task.max_nodes
    checked = 0
    for t in range(80):
        a = random_actions(rng, len(slots), N)
        x0 = np.array([env.slot_data(s)[1].qpos[0] for s in slots])
        res = env.step(slots, a)
        x1 = np.array([env.slot_data(s)[1].qpos[0] for s in slots])
        terms = sum(res.info[k] for k in ("reward_forward", "reward_alive", "reward_ctrl", "reward_failure"))
        np.testing.assert_array_equal(res.reward, terms)
        ok = res.info["unstable"] == 0
        np.testing.assert_allclose(res.info["reward_forward"][ok], ((x1 - x0) / spec.control_dt)[ok], rtol=1e-12)
        np.testing.assert_array_equal(res.info["reward_alive"][ok], spec.alive_bonus)
        for j, s in enumerate(slots):
            n = designs[s].n_bodies
            want = -spec.ctrl_cost * np.mean(np.clip(a[j, 1:n].astype(np.float64), -1, 1) ** 2)
            assert res.info["reward_ctrl"][j] == pytest.approx(want, rel=1e-12, abs=0)
            np.testing.assert_allclose(env.slot_data(s)[1].ctrl, np.clip(a[j, 1:n], -1, 1))
        checked += int(ok.sum())
        done = res.terminated | res.truncated
        if done.any():
            env.reset(slots[done], [designs[s] for s in slots[done]], [100 + t + int(s) for s in slots[done]])
    assert checked > 120
    assert env.cached_designs() == len(designs)  # re-used designs are not recompiled


TERMS = ("reward_forward", "reward_alive", "reward_ctrl", "reward_failure")


def run_steps(task: RobotTask, designs, steps: int = 40):
    """``steps`` steps of fixed random actions from fixed seeds (ended slots restart)."""
    env = task.make_control_env(len(designs))
    slots = reset_env(env, designs)
    rng = np.random.default_rng(5)
    out = []
    for t in range(steps):
        res = env.step(slots, random_actions(rng, len(slots), task.max_nodes))
        out.append((res, env.observe(slots)["nodes"]))
        done = res.terminated | res.truncated
        if done.any():
            env.reset(slots[done], [designs[s] for s in slots[done]], [50 + t + int(s) for s in slots[done]])
    return out


@pytest.mark.parametrize("name", NAMES)
def test_reward_terms_are_summed_in_order(name):
    from edison.tasks.robots.env import total_reward

    task = RobotTask(name, max_episode_steps=25, failure_penalty=-2.0)
    stranger = rb.seed_robot("swimmer" if name != "swimmer" else "locomotion2d")  # fails: another task's
    for res, _ in run_steps(task, [task.null_design(), grown(name, 6), stranger]):
        assert list(res.info)[: len(TERMS)] == list(TERMS)
        terms = {k: res.info[k] for k in TERMS}
        np.testing.assert_array_equal(res.reward, total_reward(terms))
        np.testing.assert_array_equal(res.reward, ((terms["reward_forward"] + terms["reward_alive"])
                                                   + terms["reward_ctrl"]) + terms["reward_failure"])
        assert res.info["reward_failure"][2] == -2.0 and res.terminated[2]  # a robot of another task


@pytest.mark.parametrize("name", ["swimmer", "locomotion2d"])
def test_reward_weights_scale_their_terms_only(name):
    """The weights change the reward and nothing else: the same states, ends and terms scaled."""
    spec = SPECS[name]
    designs = [grown(name, 7), grown(name, 8)]
    base = run_steps(RobotTask(name, max_episode_steps=30), designs)
    new = run_steps(RobotTask(name, max_episode_steps=30, forward_weight=2.0, alive_bonus=0.25, ctrl_cost=0.5),
                    designs)
    ctrl_scale = 0.5 / spec.ctrl_cost if spec.ctrl_cost else None
    changed = False
    for (a, nodes_a), (b, nodes_b) in zip(base, new):
        np.testing.assert_array_equal(nodes_a, nodes_b)
        np.testing.assert_array_equal(a.terminated, b.terminated)
        np.testing.assert_array_equal(a.truncated, b.truncated)
        np.testing.assert_array_equal(b.info["reward_forward"], 2.0 * a.info["reward_forward"])
        np.testing.assert_array_equal(b.info["reward_alive"], 0.25)
        assert (b.info["reward_ctrl"] < 0).all()
        if ctrl_scale is not None:
            np.testing.assert_allclose(b.info["reward_ctrl"], ctrl_scale * a.info["reward_ctrl"], rtol=1e-12)
        else:
            assert (a.info["reward_ctrl"] == 0).all()
        changed |= bool((a.reward != b.reward).any())
    assert changed


def test_reward_weights_default_to_the_spec_and_are_checked():
    for name in NAMES:
        t = RobotTask(name)
        assert (t.forward_weight, t.alive_bonus, t.ctrl_cost) == (1.0, SPECS[name].alive_bonus, SPECS[name].ctrl_cost)
        env = t.make_control_env(1)
        assert (env.forward_weight, env.alive_bonus, env.ctrl_cost) == (1.0, SPECS[name].alive_bonus,
                                                                         SPECS[name].ctrl_cost)
    assert RobotTask("swimmer", alive_bonus=1).alive_bonus == 1.0 and RobotTask("swimmer", ctrl_cost=0).ctrl_cost == 0.0
    for bad in ({"forward_weight": "fast"}, {"alive_bonus": float("nan")}, {"ctrl_cost": float("inf")},
                {"ctrl_cost": [1]}):
        key = next(iter(bad))
        with pytest.raises(ValueError, match=key):
            RobotTask("locomotion2d", **bad)
        with pytest.raises(ValueError, match=key):
            RobotEnv("locomotion2d", 1, **bad)


def test_reward_weights_are_task_arguments_of_the_command_line(tmp_path, capsys):
    import json

    from edison.cli import main
    from edison.core.task import make_task

    tiny = ["--steps", "60", "--set", "batch_size=30", "--set", "minibatch=30", "--set", "epochs=1",
            "--set", "hidden=[8]", "--set", "eval_episodes=1", "--set", "top_k=1", "--set", "num_envs=2",
            "--set", "workers=1", "--set", "torch_threads=1", "--set", "reeval_top=1", "--quiet",
            "--task-arg", "max_episode_steps=5", "--task-arg", "skeleton_steps=1", "--task-arg", "attribute_steps=1"]
    out = tmp_path / "run"
    assert main(["train", "--task", "locomotion2d", "--out", str(out), *tiny,
                 "--task-arg", "alive_bonus=0.5", "--set", "task.forward_weight=0"]) == 0
    args = json.loads((out / "config.json").read_text())["task_args"]
    assert args["alive_bonus"] == 0.5 and args["forward_weight"] == 0
    task = make_task("locomotion2d", **args)
    res = run_steps(task, [task.null_design()], steps=3)[0][0]
    assert res.info["reward_alive"][0] == 0.5 and res.info["reward_forward"][0] == 0.0 and res.reward[0] == 0.5
    capsys.readouterr()
    for unknown in (["--task-arg", "alive_weight=1"], ["--set", "task.healthy_reward=1"]):
        assert main(["train", "--task", "locomotion2d", "--out", str(tmp_path / "bad"), *tiny, *unknown]) == 2
        msg = capsys.readouterr().err
        assert msg.startswith("edison: error:") and unknown[1].split("=")[0].split(".")[-1] in msg
        assert "alive_bonus" in msg and "ctrl_cost" in msg and "forward_weight" in msg
    assert not (tmp_path / "bad").exists()


# -- episode ends ---------------------------------------------------------------------------------------
def step_once(env: RobotEnv, edit=None):
    env.reset([0], [rb.seed_robot(env.spec.name)], [0])
    if edit is not None:
        model, data = env.slot_data(0)
        edit(data)
    return env.step([0], np.zeros((1, env.max_nodes)))


def test_planar_termination_rules():
    for name, min_h in (("locomotion2d", 0.7), ("gapcrosser", 1.0)):
        env = RobotEnv(name, 1)
        assert not step_once(env).terminated[0]

        def tilt(d, ang):
            d.qpos[2] = ang

        assert not step_once(env, lambda d: tilt(d, math.radians(15))).terminated[0]
        assert step_once(env, lambda d: tilt(d, math.radians(25))).terminated[0]
        assert step_once(env, lambda d: tilt(d, -math.radians(25))).terminated[0]

        def lift(d):
            d.qpos[1] = 2.3

        r = step_once(env, lift)
        assert r.terminated[0] and not r.truncated[0] and r.info["unstable"][0] == 0
        assert r.reward[0] == pytest.approx(r.info["reward_forward"][0] + SPECS[name].alive_bonus)

        def low(d):
            if name == "gapcrosser":
                d.qpos[0] = 1.6  # over the first gap (1.12 .. 2.08): nothing holds it up
                d.qpos[1] = 0.95
            else:
                d.qpos[1] = 0.68  # the limb tip (0.65 below the root) rests on the floor

        r = step_once(env, low)
        assert r.terminated[0] and env.slot_data(0)[1].qpos[1] < min_h


def test_3d_termination_rules():
    env = RobotEnv("locomotion3d", 1)
    assert not step_once(env).terminated[0]

    def rot(deg):
        def f(d):
            h = math.radians(deg) / 2
            d.qpos[3:7] = [math.cos(h), math.sin(h), 0.0, 0.0]
        return f

    assert not step_once(env, rot(50)).terminated[0]
    assert step_once(env, rot(70)).terminated[0]
    assert step_once(env, rot(180)).terminated[0]

    def high(d):
        d.qpos[2] = 2.2

    assert step_once(env, high).terminated[0]

    def below(d):
        d.qpos[2] = -0.5

    assert step_once(env, below).terminated[0]


def test_swimmer_only_time_limit_and_truncation():
    env = RobotEnv("swimmer", 2, max_episode_steps=25)
    env.reset([0, 1], [rb.seed_robot("swimmer"), grown("swimmer", 5)], [0, 1])
    m, d = env.slot_data(0)
    d.qpos[2] = 3.0  # any orientation is fine
    rng = np.random.default_rng(0)
    for t in range(25):
        r = env.step([0, 1], random_actions(rng, 2, 14))
        assert not r.terminated.any()
        assert r.truncated.all() == (t == 24) and r.truncated.any() == (t == 24)
    with pytest.raises(ValueError, match="no running episode"):
        env.step([0], np.zeros((1, 14)))
    assert np.isfinite(env.observe([0, 1])["nodes"]).all()  # valid after the end


@pytest.mark.parametrize("name", NAMES)
def test_truncation_with_a_small_limit(name):
    env = RobotEnv(name, 2, max_episode_steps=3)
    reset_env(env, [rb.seed_robot(name), rb.seed_robot(name)])
    for t in range(3):
        r = env.step([0, 1], np.zeros((2, env.max_nodes)))
        assert not r.terminated.any()
        assert (r.truncated == (t == 2)).all()


def test_reset_raises_gap_crosser_robots_off_the_ground():
    # 2D Locomotion starts where qpos0 puts the root, as Transform2Act's hopper (no raise)
    env = RobotEnv("locomotion2d", 1)
    env.reset([0], [full_down("locomotion2d")], [3])
    assert abs(env.slot_data(0)[1].qpos[1] - 1.25) <= 0.005
    for name in ("gapcrosser",):
        r = full_down(name)  # limbs reach to z -0.35 at qpos0
        env = RobotEnv(name, 1)
        env.reset([0], [r], [3])
        model, data = env.slot_data(0)
        ground = model.geom_bodyid == 0
        assert not ground[data.contact.geom].any()
        raised = data.qpos[1] - 1.25
        k = round(raised / SPECS[name].reset_raise_step)
        assert k >= 1 and abs(raised - k * SPECS[name].reset_raise_step) <= 0.005 + 1e-9
        # one raise less would touch the ground
        d2 = mujoco.MjData(model)
        d2.qpos[:] = data.qpos
        d2.qpos[1] -= SPECS[name].reset_raise_step
        mujoco.mj_forward(model, d2)
        assert ground[d2.contact.geom].any()
        # the seed needs no raise: its height is the noisy 1.25
        env.reset([0], [rb.seed_robot(name)], [3])
        assert abs(env.slot_data(0)[1].qpos[1] - 1.25) <= 0.005


def test_siblings_do_not_collide_other_self_pairs_do():
    r = full_down("locomotion2d")
    env = RobotEnv("locomotion2d", 1)
    env.reset([0], [r], [0])
    model, data = env.slot_data(0)
    body = model.geom_bodyid - 1  # robot body index of each geom (-1: ground)
    pairs = {tuple(sorted(body[g])) for g in data.contact.geom}
    self_pairs = {p for p in pairs if p[0] >= 0}
    parents = [b.parent for b in r.bodies]
    assert self_pairs, "the stacked copies overlap their cousins"
    for i, j in self_pairs:
        assert parents[i] != j and parents[j] != i and parents[i] != parents[j]
    # without the exclusions the stacked siblings would touch
    raw = mujoco.MjModel.from_xml_string(mjcf.compile_mjcf(r, SPECS["locomotion2d"]))
    rd = mujoco.MjData(raw)
    rd.qpos[:] = data.qpos
    mujoco.mj_forward(raw, rd)
    raw_pairs = {tuple(sorted(raw.geom_bodyid[g] - 1)) for g in rd.contact.geom}
    assert any(p[0] >= 0 and parents[p[0]] == parents[p[1]] for p in raw_pairs)


# -- failures -------------------------------------------------------------------------------------------
def test_failing_design_is_penalised_not_raised(monkeypatch):
    good = rb.seed_robot("locomotion2d")
    bad = grown("locomotion2d", 7)
    real = mjcf.compile_mjcf

    def corrupt(robot, spec, terrain=None):
        return "<mujoco><worldbody><body" if robot == bad else real(robot, spec, terrain)

    monkeypatch.setattr(mjcf, "compile_mjcf", corrupt)
    task = RobotTask("locomotion2d", failure_penalty=-3.0)
    env = task.make_control_env(3)
    env.reset([0, 1, 2], [good, bad, "not a robot"], [0, 1, 2])
    assert env.slot_data(1) is None and "ValueError" in env.slot_error(1)
    obs = env.observe([0, 1, 2])
    assert obs["node_mask"][1].sum() == bad.n_bodies and obs["node_mask"][2].sum() == 1
    assert np.isfinite(obs["nodes"]).all() and (obs["nodes"][1, :, 4:9] == 0).all()
    r = env.step([0, 1, 2], np.zeros((3, 14)))
    assert r.terminated.tolist() == [False, True, True]
    assert r.reward[1:].tolist() == [-3.0, -3.0]
    assert r.info["design_failed"].tolist() == [0.0, 1.0, 1.0]
    assert r.info["reward_failure"].tolist() == [0.0, -3.0, -3.0]
    assert r.info["reward_forward"][1:].tolist() == [0.0, 0.0]
    assert r.info["unstable"].tolist() == [0.0, 0.0, 0.0]
    assert not r.truncated.any()


@pytest.mark.parametrize("name", NAMES)
def test_unstable_simulation_is_caught(name, quiet_mujoco):
    task = RobotTask(name, failure_penalty=-2.0)
    env = task.make_control_env(2)
    reset_env(env, [task.null_design(), task.null_design()])
    before = env.observe([0, 1])

    def blow(d):
        d.qvel[:] = 1e12

    blow(env.slot_data(0)[1])
    env.slot_data(1)[1].qpos[-1] = np.nan
    r = env.step([0, 1], np.zeros((2, env.max_nodes)))
    assert r.terminated.all() and not r.truncated.any()
    assert r.info["unstable"].tolist() == [1.0, 1.0]
    assert r.reward.tolist() == [-2.0, -2.0]
    after = env.observe([0, 1])
    np.testing.assert_array_equal(after["nodes"], before["nodes"])  # the last good observation
    assert any("QVEL" in m for m in quiet_mujoco) and any("QPOS" in m for m in quiet_mujoco)


def test_non_finite_actions_count_as_zero():
    env = RobotEnv("swimmer", 1)
    env.reset([0], [rb.seed_robot("swimmer")], [0])
    a = np.full((1, 14), np.nan)
    r = env.step([0], a)
    assert r.info["unstable"][0] == 0 and (env.slot_data(0)[1].ctrl == 0).all()
    with pytest.raises(ValueError, match="shape"):
        env.step([0], np.zeros((1, 13)))


# -- determinism and the model cache ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["locomotion2d", "locomotion3d"])
def test_same_seeds_same_trajectories(name):
    designs = [rb.seed_robot(name), grown(name, 8), grown(name, 9)]
    runs = []
    for _ in range(2):
        env = RobotEnv(name, 3)
        reset_env(env, designs, seeds=[11, 12, 13])
        rng = np.random.default_rng(5)
        traj = [env.observe([0, 1, 2])["nodes"]]
        for _ in range(30):
            r = env.step([0, 1, 2], random_actions(rng, 3, env.max_nodes))
            traj.append(r.reward)
            traj.append(env.observe([0, 1, 2])["nodes"])
            done = r.terminated | r.truncated
            if done.any():
                idx = np.flatnonzero(done)
                env.reset(idx, [designs[i] for i in idx], [int(i) + 50 for i in idx])
        runs.append(traj)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    env = RobotEnv(name, 2)
    reset_env(env, [designs[0], designs[0]], seeds=[1, 2])
    o = env.observe([0, 1])["nodes"]
    assert not np.array_equal(o[0], o[1])  # different seeds, different noise


def test_model_cache_is_lru():
    designs = [rb.seed_robot("swimmer"), grown("swimmer", 1), grown("swimmer", 2)]
    env = RobotEnv("swimmer", 1, cache_size=2)
    for d in designs:
        env.reset([0], [d], [0])
    assert env.cached_designs() == 2
    env.reset([0], [designs[2]], [0])
    assert env.cached_designs() == 2


# -- the task -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mask_skeleton", [False, True])
@pytest.mark.parametrize("name", NAMES)
def test_design_round_trip(name, mask_skeleton):
    task = RobotTask(name, mask_skeleton=mask_skeleton)
    N = task.max_nodes
    assert task.design_steps == 10
    assert [task.design_stage(t) for t in range(10)] == ["skeleton"] * 5 + ["attribute"] * 5
    assert task_stages(task) == ("skeleton", "attribute", "control")
    rng = np.random.default_rng(2)
    designs = [task.null_design()] * 3
    for t in range(task.design_steps):
        obs = task.design_observe(designs, t)
        stage = task.design_stage(t)
        assert obs["nodes"].shape == (3, N, 9) and obs["stage"].dtype == np.float32
        assert (obs["stage"] == ([1, 0, 0] if stage == "skeleton" else [0, 1, 0])).all()
        for b, r in enumerate(designs):
            n = r.n_bodies
            np.testing.assert_array_equal(obs["nodes"][b, :n], rb.node_features_design(r))
            assert (obs["nodes"][b, n:] == 0).all() and obs["node_mask"][b].sum() == n
            assert (obs["slot"][b, :n] == rb.body_slots(r)).all()
        if stage == "skeleton":
            assert "attr_mask" not in obs
            m = obs["action_mask"]
            assert m.shape == (3, N, 3)
            actions = np.zeros((3, N), dtype=np.int64)
            for b, r in enumerate(designs):
                n = r.n_bodies
                # unmasked by default (the reference's rule), where forbidden moves are no-ops
                np.testing.assert_array_equal(m[b, :n], rb.skeleton_mask(r) if mask_skeleton else True)
                assert (m[b, n:] == [True, False, False]).all()
                for i in range(n):
                    actions[b, i] = rng.choice(np.flatnonzero(m[b, i]))
                actions[b, n:] = 2  # padding: ignored
            new = task.design_apply(designs, t, actions)
            allowed = [np.take_along_axis(rb.skeleton_mask(r), actions[b, : r.n_bodies, None], 1)[:, 0]
                       for b, r in enumerate(designs)]
            if mask_skeleton:
                assert all(a.all() for a in allowed)
            want = [rb.apply_skeleton(r, np.where(allowed[b], actions[b, : r.n_bodies], rb.NOOP))
                    for b, r in enumerate(designs)]
        else:
            assert "action_mask" not in obs
            m = obs["attr_mask"]
            assert m.shape == (3, N, 5)
            actions = rng.normal(0, 0.5, (3, N, 5)).astype(np.float32)
            for b, r in enumerate(designs):
                n = r.n_bodies
                np.testing.assert_array_equal(m[b, :n], rb.attribute_mask(r))
                assert not m[b, n:].any()
            clean = np.where(m, actions, 0.0)
            actions[~m] = np.nan  # masked entries are ignored, whatever they hold
            new = task.design_apply(designs, t, actions)
            want = [rb.apply_attributes(r, clean[b, : r.n_bodies]) for b, r in enumerate(designs)]
        assert new == want
        designs = new
    for d in designs:
        js = task.design_to_json(d)
        back = task.design_from_json(js)
        assert back == d and task.design_key(back) == task.design_key(d)
        assert task.describe_design(d) == f"{d.n_bodies} bodies, depth {max(b.depth for b in d.bodies)}"
    other = "swimmer" if name != "swimmer" else "locomotion2d"
    for bad in ({"spec": other, "bodies": rb.to_json(rb.seed_robot(other))["bodies"]}, "{oops", [], {"spec": name}):
        with pytest.raises(DesignError):
            task.design_from_json(bad)
    with pytest.raises(DesignError):
        task.design_to_json("nope")


def test_task_settings():
    assert [type(c(max_episode_steps=5)).__name__ for c in (SwimmerTask, Locomotion2DTask, Locomotion3DTask,
                                                             GapCrosserTask)]
    assert GapCrosserTask().name == "gapcrosser" and GapCrosserTask().train_defaults["gamma"] == 0.999
    t = RobotTask("swimmer", skeleton_steps=2, attribute_steps=1, max_episode_steps=7)
    assert t.design_steps == 3 and t.design_stage(1) == "skeleton" and t.design_stage(2) == "attribute"
    assert t.make_control_env(2, "eval").max_episode_steps == 7
    assert t.eval_suites() == ["eval"]
    with pytest.raises(ValueError):
        t.make_control_env(2, "heldout")
    with pytest.raises(ValueError):
        t.design_observe([t.null_design()], 3)
    with pytest.raises(ValueError):
        RobotTask("walker")
    with pytest.raises(ValueError):
        RobotTask("swimmer", render="svg")
    cfg = resolve(Locomotion2DTask().train_defaults, {})
    assert (cfg.gamma, cfg.batch_size, cfg.minibatch, cfg.epochs, cfg.lr, cfg.critic_lr, cfg.max_grad_norm,
            cfg.ent_coef) == (0.995, 50_000, 2048, 10, 5e-5, 3e-4, 40.0, 0.0)


def test_the_robot_env_imports_no_graph_library():
    """The stage names live with the robots: the env needs neither torch nor torch_geometric,
    and the graph policy reads the same tuple."""
    import subprocess
    import sys

    code = "import sys, edison.tasks.robots.env; print('torch_geometric' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "False"]
    from edison.models import gnn

    assert gnn.STAGES is rb.STAGES == ("skeleton", "attribute", "control")


# -- pictures -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_render_fallback_draws_the_robot(name, monkeypatch):
    def no_gl(*args, **kwargs):
        raise RuntimeError("no OpenGL here")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    monkeypatch.setitem(robot_render._gl, "error", "")
    task = RobotTask(name)
    for d in (task.null_design(), grown(name, 3)):
        img = task.render_design(d)
        assert img.dtype == np.uint8 and img.shape == (240, 320, 3)
        body_px = (np.abs(img.astype(int) - robot_render._BACKGROUND).sum(axis=2) > 0) & (
            (img != robot_render._GROUND).any(axis=2)
        )
        assert body_px.sum() > 200
    assert "no OpenGL" in robot_render.broken()
    np.testing.assert_array_equal(RobotTask(name, render="lines").render_design(task.null_design()),
                                  draw_robot(task.null_design()))
    with pytest.raises(RuntimeError):
        RobotTask(name, render="mujoco").render_design(task.null_design())


@pytest.mark.parametrize("task", ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"])
def test_models_compile_single_threaded_and_identical_to_the_threaded_compiler(task):
    # The threaded compiler starts a thread pool per model (most of a compile's time); edison asks
    # for the single-threaded one, which must give the very same model, byte for byte.
    xml = mjcf.compile_mjcf(full_down(task), SPECS[task])
    assert xml.count('usethread="false"') == 1

    def saved(text):
        m = mujoco.MjModel.from_xml_string(text)
        buf = np.zeros(mujoco.mj_sizeModel(m), dtype=np.uint8)
        mujoco.mj_saveModel(m, None, buf)
        return buf

    single, threaded = saved(xml), saved(xml.replace(' usethread="false"', ""))
    assert single.size == threaded.size and np.array_equal(single, threaded)
