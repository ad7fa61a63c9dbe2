"""Robot designs: specs, design moves and rules, JSON, and the compiled MuJoCo models."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from edison.core.task import DesignError
from edison.tasks.robots.body import (
    ADD,
    EXT_START,
    GEAR,
    NOOP,
    OFFSET_A,
    OFFSET_B,
    RADIUS,
    REMOVE,
    Body,
    Robot,
    apply_attributes,
    apply_skeleton,
    attribute_bounds,
    attribute_mask,
    attribute_obs,
    attribute_values,
    body_slots,
    body_starts,
    bone_vectors,
    canonical_key,
    edges,
    fold,
    from_json,
    from_unit,
    hinge_axes,
    max_bodies,
    node_features_design,
    seed_robot,
    skeleton_mask,
    structural_max_bodies,
    to_json,
    to_unit,
)
from edison.tasks.robots.mjcf import build_model, compile_mjcf
from edison.tasks.robots.specs import (
    GAPCROSSER,
    LOCOMOTION2D,
    LOCOMOTION3D,
    SPECS,
    SWIMMER,
    GapTerrain,
)

NAMES = ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]
N_ROOT_JOINTS = {"swimmer": 3, "locomotion2d": 3, "locomotion3d": 1, "gapcrosser": 3}


def grow(robot: Robot, steps: int) -> Robot:
    for _ in range(steps):
        robot = apply_skeleton(robot, skeleton_mask(robot)[:, ADD].astype(np.int64))
    return robot


def body_id(model: mujoco.MjModel, i: int) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"b{i}")


def check_model(robot: Robot, model: mujoco.MjModel) -> None:
    spec = robot.spec
    n = robot.n_bodies
    assert model.nbody == n + 1  # + world
    assert model.njnt == N_ROOT_JOINTS[spec.name] + n - 1
    assert model.nu == n - 1
    for i in range(n):
        assert body_id(model, i) == i + 1  # canonical order is MuJoCo's depth-first order
        parent = robot.bodies[i].parent
        assert model.body_parentid[i + 1] == parent + 1
    for i in range(1, n):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}")
        a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"m{i}")
        assert model.jnt_bodyid[j] == i + 1
        assert a == i - 1 and model.actuator_trnid[a, 0] == j
    vals = attribute_values(robot)
    np.testing.assert_allclose(model.actuator_gear[:, 0], vals[1:, GEAR], rtol=1e-9)
    assert np.all(model.actuator_ctrlrange == np.array([-1.0, 1.0]))


# -- specs -------------------------------------------------------------------------------------------
def test_specs_hold_the_task_numbers():
    assert set(SPECS) == set(NAMES)
    assert LOCOMOTION2D.plane == GAPCROSSER.plane == "xz" and SWIMMER.plane == "xy" and LOCOMOTION3D.plane == "3d"
    assert math.isclose(LOCOMOTION2D.control_dt, 0.008) and math.isclose(GAPCROSSER.control_dt, 0.008)
    assert math.isclose(SWIMMER.control_dt, 0.04) and math.isclose(LOCOMOTION3D.control_dt, 0.04)
    assert [SPECS[n].gamma for n in NAMES] == [0.995, 0.995, 0.995, 0.999]
    assert SWIMMER.offset_bounds == (-1.5, 1.5) and SWIMMER.gear_bounds == (20.0, 300.0)
    assert LOCOMOTION3D.radius_bounds == (0.03, 0.10) and LOCOMOTION3D.max_children == 2
    assert not LOCOMOTION3D.root_offset and LOCOMOTION2D.root_offset
    assert (SWIMMER.fluid_viscosity, SWIMMER.fluid_density, SWIMMER.contacts) == (0.1, 4000.0, False)
    assert LOCOMOTION2D.min_height == 0.7 and GAPCROSSER.min_height == 1.0
    assert (LOCOMOTION2D.alive_bonus, GAPCROSSER.alive_bonus, SWIMMER.ctrl_cost) == (1.0, 0.1, 1e-4)
    for s in SPECS.values():
        assert s.frame_skip == 4 and s.integrator == "RK4" and s.max_depth == 4 and s.new_body_max_depth == 3
        assert s.skeleton_steps == 5 and s.attribute_steps == 5


# -- seeds and models --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_seed_compiles_loads_and_steps(name):
    spec = SPECS[name]
    robot = seed_robot(spec)
    assert robot.n_bodies == {"swimmer": 2, "locomotion2d": 2, "locomotion3d": 5, "gapcrosser": 2}[name]
    xml = compile_mjcf(robot, spec)
    assert 'coordinate="global"' not in xml and "predefined" not in xml
    model = mujoco.MjModel.from_xml_string(xml)
    check_model(robot, model)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.timestep == spec.timestep
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        data.ctrl[:] = rng.uniform(-1, 1, model.nu)
        mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()


def world_capsule_ends(model, data, geom):
    """World end points of a capsule geom (along its local z)."""
    half = model.geom_size[geom, 1]
    axis = data.geom_xmat[geom].reshape(3, 3)[:, 2]
    c = data.geom_xpos[geom]
    return c - half * axis, c + half * axis


def geom_id(model, name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)


def assert_segment(model, data, name, a, b):
    ends = world_capsule_ends(model, data, geom_id(model, name))
    ok = np.allclose(ends[0], a, atol=1e-9) and np.allclose(ends[1], b, atol=1e-9)
    ok = ok or (np.allclose(ends[0], b, atol=1e-9) and np.allclose(ends[1], a, atol=1e-9))
    assert ok, (name, ends, a, b)


def test_seed_geometry_matches_the_facts():
    for name in ("locomotion2d", "gapcrosser"):
        spec = SPECS[name]
        m = build_model(seed_robot(spec), spec)
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        assert_segment(m, d, "g0", (0, 0, 1.45), (0, 0, 1.05))
        assert_segment(m, d, "g1", (0, 0, 1.05), (0, 0, 0.6))
        assert np.allclose(m.geom_size[geom_id(m, "g1"), 0], 0.05)
        assert m.geom_friction[geom_id(m, "g1"), 0] == 2.0
        assert np.allclose(d.xanchor[m.jnt_bodyid.tolist().index(2)], (0, 0, 1.05))
        assert m.actuator_gear[0, 0] == pytest.approx(200.0)
        assert m.qpos0[1] == 1.25  # the root_z slide reads the root height
    m = build_model(seed_robot(SWIMMER), SWIMMER)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    assert_segment(m, d, "g0", (0, 0, 0), (0, -1, 0))
    assert_segment(m, d, "g1", (0, -1, 0), (0, -2, 0))
    assert np.allclose(m.geom_size[:, 0][[geom_id(m, "g0"), geom_id(m, "g1")]], 0.08)
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    assert (m.opt.viscosity, m.opt.density) == (0.1, 4000.0)
    j1 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "j1")
    assert np.allclose(m.jnt_range[j1], np.radians([-100, 100])) and m.dof_armature[m.jnt_dofadr[j1]] == 0.1
    m = build_model(seed_robot(LOCOMOTION3D), LOCOMOTION3D)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    root = np.array([0, 0, 0.4])
    for i, (x, y) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)], start=1):
        assert_segment(m, d, f"g{i}", root, root + 0.4 * np.array([x, y, 0]))
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}")
        assert np.allclose(m.jnt_axis[j], np.array([-y, x, 0]) / math.sqrt(2))
        assert np.allclose(m.jnt_range[j], np.radians([-30, 30]))
    g0 = geom_id(m, "g0")
    assert m.geom_type[g0] == mujoco.mjtGeom.mjGEOM_SPHERE and m.geom_size[g0, 0] == 0.25
    assert m.body_mass[1] == pytest.approx(5 * 4 / 3 * math.pi * 0.25**3)
    robot_geoms = [geom_id(m, f"g{i}") for i in range(5)]
    assert np.all(m.geom_conaffinity[robot_geoms] == 0) and np.all(m.geom_contype[robot_geoms] == 1)
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE


def test_bone_chain_world_positions():
    """A 3-body planar robot: every start is the parent's bone end, checked against a hand chain."""
    spec = LOCOMOTION2D
    b = attribute_bounds(spec)

    def u(k, v):
        return float(to_unit(v, b[k, 0], b[k, 1]))

    def attrs(ox, oz, gear, radius, ext):
        g = 0.0 if gear is None else u(GEAR, gear)  # the root's gear is inert
        return (u(OFFSET_A, ox), u(OFFSET_B, oz), g, u(RADIUS, radius), u(EXT_START, ext))

    robot = Robot(
        "locomotion2d",
        (
            Body(-1, 0, attrs(0.1, -0.3, None, 0.06, 0.1)),
            Body(0, 1, attrs(0.2, -0.25, 100.0, 0.04, 0.05)),
            Body(1, 2, attrs(-0.15, -0.2, 300.0, 0.07, 0.0)),
        ),
    )
    s0 = np.array([0.0, 0.0, 1.25])
    e0 = s0 + (0.1, 0, -0.3)
    e1 = e0 + (0.2, 0, -0.25)
    e2 = e1 + (-0.15, 0, -0.2)
    np.testing.assert_allclose(body_starts(robot), [s0, e0, e1], atol=1e-12)
    m = build_model(robot, spec)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for i, start in enumerate([s0, e0, e1]):
        np.testing.assert_allclose(d.xpos[i + 1], start, atol=1e-9)
    for i in (1, 2):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}")
        np.testing.assert_allclose(d.xanchor[j], [s0, e0, e1][i], atol=1e-9)

    def back(start, end, ext):
        v = end - start
        return start - ext * v / np.linalg.norm(v)

    assert_segment(m, d, "g0", back(s0, e0, 0.1), e0)
    assert_segment(m, d, "g1", back(e0, e1, 0.05), e1)
    assert_segment(m, d, "g2", e1, e2)
    np.testing.assert_allclose(m.geom_size[[geom_id(m, f"g{i}") for i in range(3)], 0], [0.06, 0.04, 0.07])
    np.testing.assert_allclose(m.actuator_gear[:, 0], [100.0, 300.0])


def test_3d_child_geometry_and_axes():
    robot = grow(seed_robot(LOCOMOTION3D), 1)  # each leg gets one child copying it
    starts = body_starts(robot)
    bones = bone_vectors(robot)
    m = build_model(robot, LOCOMOTION3D)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for i in range(1, robot.n_bodies):
        p = robot.bodies[i].parent
        np.testing.assert_allclose(starts[i], starts[p] + bones[p])
        np.testing.assert_allclose(d.xpos[i + 1], starts[i], atol=1e-9)
        assert bones[i, 2] == 0.0
        axis = hinge_axes(robot)[i]
        assert axis[2] == 0.0 and math.isclose(np.linalg.norm(axis), 1.0)
        if p:  # a child keeps its parent's axis (here its bone is a copy too, so still across it)
            np.testing.assert_array_equal(axis, hinge_axes(robot)[p])
        assert abs(axis @ bones[i]) < 1e-6
    depth2 = [i for i, b in enumerate(robot.bodies) if b.depth == 2]
    assert len(depth2) == 4
    for i in depth2:
        np.testing.assert_allclose(starts[i] - starts[0], bones[i])  # a leg's child copies its bone


# -- the sin mapping ------------------------------------------------------------------------------------
def test_sin_mapping():
    lo, hi = 20.0, 400.0
    assert from_unit(0.0, lo, hi) == pytest.approx((lo + hi) / 2)
    assert from_unit(-1.0, lo, hi) == pytest.approx(lo) and from_unit(1.0, lo, hi) == pytest.approx(hi)
    grid = np.linspace(-1, 1, 401)
    vals = from_unit(grid, lo, hi)
    assert np.all(np.diff(vals) > 0)
    np.testing.assert_allclose(to_unit(vals, lo, hi), grid, atol=1e-6)
    x = np.random.default_rng(1).uniform(-50, 50, 1000)
    f = fold(x)
    assert np.all(np.abs(f) <= 1.0)
    np.testing.assert_allclose(from_unit(f, lo, hi), from_unit(x, lo, hi), atol=1e-9)
    assert np.array_equal(fold(grid), grid)  # exact inside [-1, 1]


# -- attribute moves ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_attribute_moves_stay_in_bounds_and_load(name):
    spec = SPECS[name]
    robot = grow(seed_robot(spec), 2)
    n = robot.n_bodies
    bounds = attribute_bounds(spec)
    mask = attribute_mask(robot)
    u0 = np.array([b.attrs for b in robot.bodies])
    rng = np.random.default_rng(2)
    cases = {
        "upper": 1.0 - u0,
        "lower": -1.0 - u0,
        "zero bone": np.where(np.arange(5) < 2, -u0, 0.0),
        "big": rng.uniform(-100, 100, (n, 5)),
        "huge": np.full((n, 5), 1e6),
        "mixed": np.where(rng.random((n, 5)) < 0.5, 1.0 - u0, -1.0 - u0),
    }
    for label, act in cases.items():
        new = apply_attributes(robot, act)
        obs = attribute_obs(new)
        assert obs.dtype == np.float32 and np.all(np.abs(obs) <= 1.0), label
        assert np.all(obs[~mask] == 0.0), label  # inert attributes never move
        vals = attribute_values(new)
        ok = (vals >= bounds[:, 0] - 1e-12) & (vals <= bounds[:, 1] + 1e-12)
        assert np.all(ok | ~mask), label
        model = build_model(new, spec)
        check_model(new, model)
        data = mujoco.MjData(model)
        for _ in range(3):
            mujoco.mj_step(model, data)
        assert np.isfinite(data.qpos).all(), label
    up = attribute_values(apply_attributes(robot, cases["upper"]))
    np.testing.assert_allclose(np.where(mask, up, bounds[:, 1]), np.broadcast_to(bounds[:, 1], (n, 5)))
    zero = apply_attributes(robot, cases["zero bone"])
    assert np.all(bone_vectors(zero)[1:] == 0.0)
    assert mujoco.MjModel.from_xml_string(compile_mjcf(zero, spec)).geom_type[-1] == mujoco.mjtGeom.mjGEOM_SPHERE
    # each step: value = sin mapping of (stored u + action); the next step starts from the new u
    r = robot
    for _ in range(3):
        u = np.array([b.attrs for b in r.bodies])
        a = rng.uniform(-3, 3, (n, 5))
        r = apply_attributes(r, a)
        want = from_unit(u + a, bounds[:, 0], bounds[:, 1])
        np.testing.assert_allclose(np.where(mask, attribute_values(r), 0), np.where(mask, want, 0), atol=1e-9)
        np.testing.assert_array_equal(np.array([b.attrs for b in r.bodies]), np.where(mask, fold(u + a), u))
    assert apply_attributes(robot, np.zeros((n, 5))) == robot


def test_attribute_action_errors():
    robot = seed_robot(LOCOMOTION2D)
    with pytest.raises(ValueError, match=r"shape \(2, 5\)"):
        apply_attributes(robot, np.zeros((3, 5)))
    bad = np.zeros((2, 5))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="body 1: attribute action for 'radius'"):
        apply_attributes(robot, bad)


# -- skeleton moves -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_every_skeleton_move_loads(name):
    spec = SPECS[name]
    seen = 0
    for robot in (seed_robot(spec), grow(seed_robot(spec), 1), grow(seed_robot(spec), 2)):
        mask = skeleton_mask(robot)
        assert not mask[0, ADD] and not mask[0, REMOVE]
        for i in range(robot.n_bodies):
            for action in (ADD, REMOVE):
                if not mask[i, action]:
                    continue
                acts = np.zeros(robot.n_bodies, dtype=np.int64)
                acts[i] = action
                new = apply_skeleton(robot, acts)
                assert new.n_bodies == robot.n_bodies + (1 if action == ADD else -1)
                check_model(new, build_model(new, spec))
                seen += 1
    assert seen > 5


def test_added_child_copies_parent_and_starts_at_its_end():
    robot = seed_robot(LOCOMOTION2D)
    robot = apply_attributes(robot, np.full((2, 5), 0.3))
    new = apply_skeleton(robot, [NOOP, ADD])
    assert new.n_bodies == 3 and new.bodies[2].parent == 1 and new.bodies[2].depth == 2
    assert new.bodies[2].attrs == new.bodies[1].attrs
    starts = body_starts(new)
    np.testing.assert_allclose(starts[2], starts[1] + bone_vectors(new)[1])


def test_skeleton_step_is_simultaneous():
    # limb 1 with one leaf child c: the limb adds while c is removed, in the same step
    robot = apply_skeleton(seed_robot(LOCOMOTION2D), [NOOP, ADD])  # bodies: root, limb, c
    robot = apply_attributes(robot, np.array([[0, 0, 0, 0, 0], [0.1, 0, 0, 0, 0], [0.5, 0, 0, 0, 0]]))
    new = apply_skeleton(robot, [NOOP, ADD, REMOVE])
    assert new.n_bodies == 3
    assert new.bodies[2].attrs == robot.bodies[1].attrs  # the survivor is the limb's fresh copy
    # new bodies come after existing siblings; canonical depth-first order
    r = grow(seed_robot(LOCOMOTION2D), 2)  # root, limb, c1 (with child), c2
    assert [b.parent for b in r.bodies] == [-1, 0, 1, 2, 1]
    r3 = apply_skeleton(r, skeleton_mask(r)[:, ADD].astype(int))
    assert [b.parent for b in r3.bodies] == [-1, 0, 1, 2, 2, 1, 5, 1]


def test_invalid_skeleton_actions_raise():
    robot = grow(seed_robot(LOCOMOTION2D), 1)  # root, limb, leaf at depth 2
    with pytest.raises(ValueError, match=r"body 0: action 1 \(add child\) is not allowed: the root never adds"):
        apply_skeleton(robot, [ADD, NOOP, NOOP])
    with pytest.raises(ValueError, match=r"body 1: action 2 \(remove\) is not allowed: its depth 1"):
        apply_skeleton(robot, [NOOP, REMOVE, NOOP])
    with pytest.raises(ValueError, match=r"body 2: skeleton action 3 is not one of"):
        apply_skeleton(robot, [NOOP, NOOP, 3])
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        apply_skeleton(robot, [NOOP, NOOP])
    full = grow(seed_robot(LOCOMOTION2D), 5)
    limb_full = next(i for i in range(full.n_bodies) if full.bodies[i].depth == 1)
    acts = np.zeros(full.n_bodies, dtype=int)
    acts[limb_full] = ADD
    with pytest.raises(ValueError, match=r"already has 3 children \(at most 3\)"):
        apply_skeleton(full, acts)
    deep = next(i for i in range(full.n_bodies) if full.bodies[i].depth == 3)
    acts[:] = 0
    acts[deep] = ADD
    with pytest.raises(ValueError, match=rf"body {deep}: .*depth 3 is outside 1..2"):
        apply_skeleton(full, acts)
    inner = next(i for i in range(full.n_bodies) if full.bodies[i].depth == 2 and full.children[i])
    acts[:] = 0
    acts[inner] = REMOVE
    with pytest.raises(ValueError, match=rf"body {inner}: .*not a leaf"):
        apply_skeleton(full, acts)


@pytest.mark.parametrize("name", NAMES)
def test_random_skeleton_sequences_keep_the_rules(name):
    spec = SPECS[name]
    rng = np.random.default_rng(3)
    seed = seed_robot(spec)
    n_depth1 = sum(1 for b in seed.bodies if b.depth == 1)
    limit = max_bodies(spec)
    for episode in range(200):
        robot = seed
        for _ in range(spec.skeleton_steps):
            mask = skeleton_mask(robot)
            acts = np.array([rng.choice(np.flatnonzero(row)) for row in mask])
            robot = apply_skeleton(robot, acts)
            depths = [b.depth for b in robot.bodies]
            assert max(depths) <= spec.new_body_max_depth < spec.max_depth
            assert all(len(c) <= spec.max_children for c in robot.children[1:])
            assert len(robot.children[0]) == spec.n_root_children
            assert depths.count(1) == n_depth1
            assert robot.n_bodies <= limit
            slots = body_slots(robot)
            assert len(set(slots.tolist())) == robot.n_bodies and slots.max() < structural_max_bodies(spec)
        if episode % 50 == 0:
            check_model(robot, build_model(robot, spec))


def test_max_bodies():
    for name in ("swimmer", "locomotion2d", "gapcrosser"):
        assert max_bodies(name) == 13 and structural_max_bodies(name) == 14
        assert grow(seed_robot(name), 5).n_bodies == 13
    assert max_bodies("locomotion3d") == 29 == structural_max_bodies("locomotion3d")
    assert grow(seed_robot("locomotion3d"), 5).n_bodies == 29
    assert max_bodies("locomotion2d", steps=0) == 2
    # a buffered design refined again can go one further in the planar tasks, never past the tree
    assert grow(seed_robot("locomotion2d"), 10).n_bodies == 14


# -- observations and identity ----------------------------------------------------------------------------
def test_node_features_edges_and_slots():
    robot = grow(seed_robot(LOCOMOTION3D), 2)
    feats = node_features_design(robot)
    assert feats.shape == (robot.n_bodies, 9) and feats.dtype == np.float32
    assert np.all(feats[:, :4].sum(axis=1) == 1.0)
    assert np.array_equal(feats[:, :4].argmax(axis=1), [b.depth for b in robot.bodies])
    np.testing.assert_array_equal(feats[:, 4:], attribute_obs(robot))
    e = edges(robot)
    assert e.shape == (2, 2 * (robot.n_bodies - 1)) and e.dtype == np.int64
    pairs = set(map(tuple, e.T.tolist()))
    for i, b in enumerate(robot.bodies[1:], start=1):
        assert (i, b.parent) in pairs and (b.parent, i) in pairs
    # a body keeps its slot when an unrelated leaf goes away
    slots = body_slots(robot)
    leaf = robot.n_bodies - 1
    assert robot.bodies[leaf].depth >= 2 and not robot.children[leaf]
    acts = np.zeros(robot.n_bodies, dtype=int)
    acts[leaf] = REMOVE
    smaller = apply_skeleton(robot, acts)
    np.testing.assert_array_equal(body_slots(smaller), slots[:-1])


# -- JSON and keys ----------------------------------------------------------------------------------------
def random_robot(name: str, rng: np.random.Generator) -> Robot:
    robot = seed_robot(name)
    for _ in range(5):
        mask = skeleton_mask(robot)
        robot = apply_skeleton(robot, np.array([rng.choice(np.flatnonzero(row)) for row in mask]))
    return apply_attributes(robot, rng.normal(0, 0.7, (robot.n_bodies, 5)))


@pytest.mark.parametrize("name", NAMES)
def test_json_round_trip_and_key(name):
    rng = np.random.default_rng(4)
    for _ in range(10):
        robot = random_robot(name, rng)
        text = json.dumps(to_json(robot))
        back = from_json(json.loads(text), spec=name)
        assert back == robot and hash(back) == hash(robot)
        assert canonical_key(back) == canonical_key(robot)
        assert from_json(text) == robot
        noisy_bodies = [robot.bodies[0]] + [
            Body(b.parent, b.depth, tuple(float(np.clip(u + 1e-9, -1, 1)) for u in b.attrs)) for b in robot.bodies[1:]
        ]
        noisy = Robot(name, tuple(noisy_bodies))
        assert canonical_key(noisy) == canonical_key(robot)
        moved = apply_attributes(robot, np.where(attribute_mask(robot), 0.01, 0.0))
        assert canonical_key(moved) != canonical_key(robot)
    assert canonical_key(seed_robot(name)) != canonical_key(grow(seed_robot(name), 1))


def test_key_ignores_sibling_order():
    robot = seed_robot(LOCOMOTION3D)
    legs = robot.bodies[1:]
    swapped = Robot("locomotion3d", (robot.bodies[0], legs[2], legs[0], legs[3], legs[1]))
    assert swapped != robot and canonical_key(swapped) == canonical_key(robot)


def good_json():
    return to_json(grow(seed_robot(LOCOMOTION2D), 2))


def mutate(fn):
    data = good_json()
    fn(data)
    return data


def set_u(i, k, value):
    return mutate(lambda d: d["bodies"][i]["u"].__setitem__(k, value))


@pytest.mark.parametrize(
    "data, message",
    [
        ([1, 2], "JSON object with keys 'spec' and 'bodies', got list"),
        ("{not json", "not valid JSON"),
        ({"spec": "locomotion2d"}, "missing 'bodies'"),
        (mutate(lambda d: d.update(extra=1)), "unknown keys 'extra'"),
        (mutate(lambda d: d.update(spec="walker")), "unknown robot spec 'walker'"),
        (mutate(lambda d: d.update(bodies=[])), "non-empty list"),
        (mutate(lambda d: d["bodies"].__setitem__(1, 5)), "body 1 must be an object"),
        (mutate(lambda d: d["bodies"][1].pop("u")), "body 1 must have exactly the keys"),
        (mutate(lambda d: d["bodies"][1].update(parent=1.0)), "body 1: parent and depth must be integers"),
        (mutate(lambda d: d["bodies"][0].update(parent=0)), "body 0 is the root: parent must be -1"),
        (mutate(lambda d: d["bodies"][2].update(parent=3)), r"body 2: parent 3 must be an earlier body \(0..1\)"),
        (mutate(lambda d: d["bodies"][2].update(depth=1)), "body 2: depth 1 but its parent 1 has depth 1"),
        (mutate(lambda d: d["bodies"][1]["u"].pop()), "body 1: 'u' must be a list of 5 numbers"),
        (set_u(1, 3, "x"), "body 1: attribute 'radius' = 'x' is not a number"),
        (set_u(1, 3, True), "attribute 'radius' = True is not a number"),
        (set_u(1, 2, float("nan")), "body 1: attribute 'gear' = nan is not finite"),
        (set_u(1, 4, float("inf")), "'ext_start' = inf is not finite"),
        (set_u(1, 0, 1.5), "'offset_a' = 1.5 is outside the normalised range"),
        (set_u(1, 0, -1.0000001), "'offset_a' = -1.0000001 is outside the normalised range"),
        (set_u(0, 2, 0.5), "body 0: attribute 'gear' is inert"),
    ],
)
def test_design_errors(data, message):
    with pytest.raises(DesignError, match=message):
        from_json(data)


def test_design_errors_on_tree_rules():
    def body(parent, depth, u=0.0):
        return {"parent": parent, "depth": depth, "u": [u] * 5}

    root = {"parent": -1, "depth": 0, "u": [0.0, 0.0, 0.0, 0.0, 0.0]}
    with pytest.raises(DesignError, match="the design is for task 'locomotion2d', not 'swimmer'"):
        from_json(good_json(), spec="swimmer")
    # the root must keep exactly the seed's children
    with pytest.raises(DesignError, match="the root has 2 children; locomotion2d robots keep the seed's 1"):
        from_json({"spec": "locomotion2d", "bodies": [root, body(0, 1), body(0, 1)]})
    with pytest.raises(DesignError, match="the root has 0 children"):
        from_json({"spec": "locomotion2d", "bodies": [root]})
    # too many children
    many = [root, body(0, 1)] + [body(1, 2)] * 4
    with pytest.raises(DesignError, match="body 1 has 4 children; at most 3 allowed"):
        from_json({"spec": "locomotion2d", "bodies": many})
    ant = [root] + [body(0, 1)] * 4 + [body(4, 2)] * 3
    with pytest.raises(DesignError, match="body 4 has 3 children; at most 2 allowed"):
        from_json({"spec": "locomotion3d", "bodies": ant})
    with pytest.raises(DesignError, match="body 0: attribute 'radius' is inert for the locomotion3d root"):
        bad_root = {"parent": -1, "depth": 0, "u": [0, 0, 0, 0.2, 0]}
        from_json({"spec": "locomotion3d", "bodies": [bad_root] + [body(0, 1)] * 4})
    # too deep
    deep = [root, body(0, 1), body(1, 2), body(2, 3), body(3, 4)]
    with pytest.raises(DesignError, match="body 4: depth 4 exceeds the maximum body depth 3"):
        from_json({"spec": "locomotion2d", "bodies": deep})
    # not canonical: body 3's parent (1) is fine, but body 4 hangs under body 2 after body 3 closed it
    order = [root, body(0, 1), body(1, 2), body(1, 2), body(2, 3)]
    with pytest.raises(DesignError, match="body 4: bodies are not in canonical order"):
        from_json({"spec": "locomotion2d", "bodies": order})
    with pytest.raises(DesignError, match="unknown robot spec"):
        Robot("walker", seed_robot(LOCOMOTION2D).bodies)


# -- Gap Crosser terrain ---------------------------------------------------------------------------------------
def test_gap_terrain_geometry():
    # the measured geometry is checked against Transform2Act's numbers in test_t2a_robot.py
    terrain = GAPCROSSER.terrain
    assert isinstance(terrain, GapTerrain)
    m = build_model(seed_robot(GAPCROSSER), GAPCROSSER)
    assert m.nhfield == 1 and (m.hfield_nrow[0], m.hfield_ncol[0]) == (terrain.nrow, terrain.ncol)
    for k, x in enumerate(terrain.copies_x):
        g = geom_id(m, f"terrain{k}")
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_HFIELD and m.geom_bodyid[g] == 0
        np.testing.assert_allclose(m.geom_pos[g], [x, 0.0, terrain.z])
    rows = m.hfield_data.reshape(terrain.nrow, terrain.ncol)
    np.testing.assert_allclose(rows, np.tile(terrain.profile(), (terrain.nrow, 1)), atol=1e-6)
    assert geom_id(m, "floor") == -1
    # the seed's foot (z 0.55) is above the ground top and touches nothing
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert d.ncon == 0
    # a custom terrain overrides the spec's
    one = GapTerrain(copies_x=(17.0,))
    assert build_model(seed_robot(GAPCROSSER), GAPCROSSER, terrain=one).ngeom == m.ngeom - 1


def test_compile_rejects_other_spec():
    with pytest.raises(ValueError, match="robot is for task 'swimmer'"):
        compile_mjcf(seed_robot(SWIMMER), LOCOMOTION2D)
