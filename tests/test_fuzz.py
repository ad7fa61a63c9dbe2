"""Fuzzing (hypothesis) every task: random design-action sequences with attribute values up to
and beyond the bounds, random design files. Nothing may raise but the documented errors, every
design that comes out builds and steps with finite rewards, and unstable physics is penalised and
counted in the metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import edison.tasks  # noqa: F401
from edison.core.meta import DesignScheduler
from edison.core.rollout import batch_stats, collect
from edison.core.task import DesignError, make_task
from edison.core.workers import make_scheduler
from edison.config import resolve
from edison.tasks.robots.env import RobotEnv

TASKS = ["tetris", "pattern", "swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]
ROBOTS = TASKS[2:]
EXAMPLES = 20  # per task and test: 6 tasks x 3 tests x 20 = 360 cases
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.large_base_example])
_tasks: dict = {}


def task_of(name):
    if name not in _tasks:
        _tasks[name] = make_task(name)
    return _tasks[name]


def draw_design_actions(data, task, step, obs):
    if "mask" in obs:  # blocks: one allowed move per block
        m = obs["mask"]
        return np.array([[data.draw(st.sampled_from(np.flatnonzero(m[i, b]).tolist())) for b in range(m.shape[1])]
                         for i in range(m.shape[0])], dtype=np.int64)
    if task.design_stage(step) == "skeleton":
        m = obs["action_mask"]
        a = np.zeros(m.shape[:2], dtype=np.int64)
        for i in range(m.shape[0]):
            for j in np.flatnonzero(obs["node_mask"][i]):
                a[i, j] = data.draw(st.sampled_from(np.flatnonzero(m[i, j]).tolist()))
        return a
    b, n = obs["node_mask"].shape
    mode = data.draw(st.sampled_from(["normal", "bounds", "beyond", "mixed"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    normal = rng.normal(0.0, 1.0, (b, n, 5))
    bounds = rng.choice([math.pi / 2, -math.pi / 2], (b, n, 5))  # where sin reaches its bounds
    beyond = rng.choice([1e6, -1e6, 1e300, -1e300, 3 * math.pi / 2], (b, n, 5))
    if mode == "normal":
        return normal
    if mode == "bounds":
        return bounds
    if mode == "beyond":
        return beyond
    pick = rng.integers(0, 3, (b, n, 5))
    return np.choose(pick, [normal, bounds, beyond])


def draw_control_actions(data, obs):
    if "mask" in obs:
        m = obs["mask"][:, 0, :]
        return np.array([data.draw(st.sampled_from(np.flatnonzero(m[i]).tolist())) for i in range(len(m))])
    b, n = obs["act_mask"].shape
    choice = data.draw(st.sampled_from(["uniform", "extreme", "huge"]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31 - 1)))
    if choice == "uniform":
        return rng.uniform(-1, 1, (b, n)).astype(np.float32)
    if choice == "extreme":
        return rng.choice([-1.0, 1.0], (b, n)).astype(np.float32)
    return rng.choice([-1e30, 1e30, 0.0], (b, n)).astype(np.float32)  # clipped to the torque limits


def check_designs_run(task, designs, data, steps=15):
    """Every design round-trips through JSON, builds, and steps with finite rewards."""
    for d in designs:
        back = task.design_from_json(json.loads(json.dumps(task.design_to_json(d))))
        assert task.design_key(back) == task.design_key(d)
        assert isinstance(task.describe_design(d), str)
    env = task.make_control_env(len(designs), "train")
    slots = np.arange(len(designs))
    env.reset(slots, list(designs), list(range(len(designs))))
    active = np.ones(len(designs), dtype=bool)
    for _ in range(steps):
        s = slots[active]
        if s.size == 0:
            break
        obs = env.observe(s)
        for v in obs.values():
            if np.issubdtype(np.asarray(v).dtype, np.floating):
                assert np.isfinite(v).all()
        res = env.step(s, draw_control_actions(data, obs))
        assert np.isfinite(res.reward).all()
        active[s[res.terminated | res.truncated]] = False


@pytest.mark.parametrize("name", TASKS)
@FUZZ
@given(data=st.data())
def test_random_design_sequences(name, data):
    task = task_of(name)
    designs = [task.null_design()] * data.draw(st.integers(1, 3))
    for _ in range(data.draw(st.integers(1, 3))):  # designs refined again, as from the buffer
        for t in range(task.design_steps):
            obs = task.design_observe(designs, t)
            designs = task.design_apply(designs, t, draw_design_actions(data, task, t, obs))
    check_designs_run(task, designs, data)


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=6) | st.dictionaries(st.text(max_size=8), kids, max_size=6),
    max_leaves=30,
)


@pytest.mark.parametrize("name", TASKS)
@FUZZ
@given(data=st.data(), junk=JSON)
def test_random_design_files(name, data, junk):
    """Arbitrary JSON is either a design or a DesignError that says what is wrong."""
    load_and_run(task_of(name), junk, data)


def load_and_run(task, doc, data):
    """A design file is a design that runs, or a DesignError with a message."""
    try:
        d = task.design_from_json(doc)
    except DesignError as e:
        assert str(e)
        return
    check_designs_run(task, [d], data)


def _mutate(data, value):
    """A valid design file with one value replaced by something odd."""
    odd = st.one_of(st.sampled_from([None, True, "x", [], {}, -1, 0, 1, 99, 1e300, -1e300, float("nan"),
                                     float("inf"), 0.5, -0.5]), st.integers(-50, 50), st.floats())
    if isinstance(value, dict) and value:
        key = data.draw(st.sampled_from(sorted(value)))
        out = dict(value)
        how = data.draw(st.sampled_from(["drop", "replace", "recurse"]))
        if how == "drop":
            del out[key]
        elif how == "replace":
            out[key] = data.draw(odd)
        else:
            out[key] = _mutate(data, value[key])
        return out
    if isinstance(value, list) and value:
        i = data.draw(st.integers(0, len(value) - 1))
        out = list(value)
        how = data.draw(st.sampled_from(["drop", "replace", "recurse", "duplicate"]))
        if how == "drop":
            del out[i]
        elif how == "replace":
            out[i] = data.draw(odd)
        elif how == "duplicate":
            out.append(value[i])
        else:
            out[i] = _mutate(data, value[i])
        return out
    return data.draw(odd)


@pytest.mark.parametrize("name", TASKS)
@FUZZ
@given(data=st.data())
def test_mutated_design_files(name, data):
    task = task_of(name)
    designs = [task.null_design()]
    for t in range(task.design_steps):  # a grown design, so there is something to mutate
        obs = task.design_observe(designs, t)
        designs = task.design_apply(designs, t, draw_design_actions(data, task, t, obs))
    doc = json.loads(json.dumps(task.design_to_json(designs[0])))
    for _ in range(data.draw(st.integers(1, 3))):
        doc = _mutate(data, doc)
    load_and_run(task, doc, data)


class ShakyEnv(RobotEnv):
    """A real robot env whose simulation is made to blow up (huge joint velocities) at given ticks."""

    def __init__(self, *args, blow_at=(), **kw):
        super().__init__(*args, **kw)
        self.ticks, self.blow_at, self.blown = 0, set(blow_at), 0

    def step(self, slots, actions):
        self.ticks += 1
        if self.ticks in self.blow_at:
            self.slot_data(int(np.asarray(slots)[0]))[1].qvel[:] = 1e12
            self.blown += 1
        return super().step(slots, actions)


@pytest.mark.parametrize("name", ["locomotion2d", "swimmer"])
def test_unstable_physics_is_penalised_and_counted(name):
    task = make_task(name, failure_penalty=-7.0)
    cfg = resolve(task.train_defaults, {"task": name, "num_envs": 4, "restart_min": 1})
    env = ShakyEnv(task.spec, 4, 60, task.failure_penalty, blow_at=(3, 10, 25))  # short episodes
    policy = task.make_policy(cfg.hidden, 0)
    scheduler: DesignScheduler = make_scheduler(cfg, task)
    batch = collect(task, env, policy, scheduler, 400, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert env.blown == 3
    stats = batch_stats(batch)
    assert stats["unstable_episodes"] == 3 and stats["failed_designs"] == 0
    assert (batch.rewards == -7.0).sum() >= 3
    assert np.isfinite(batch.rewards).all() and np.isfinite(batch.values).all()
