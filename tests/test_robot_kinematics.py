"""Robot tasks: the per-plane kinematics (root joints and coordinates, observation layout and
bounds, start placement, healthy test), checked against MuJoCo's own names and world poses."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from edison.tasks.robots import body as rb
from edison.tasks.robots.env import RobotEnv, robot_model_xml, sim_width
from edison.tasks.robots.kinematics import FreeRoot, HorizontalPlane, VerticalPlane, kinematics
from edison.tasks.robots.specs import SPECS, SWIMMER

NAMES = ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]
KIND = {"swimmer": HorizontalPlane, "locomotion2d": VerticalPlane, "locomotion3d": FreeRoot,
        "gapcrosser": VerticalPlane}
ROOT_JOINTS = {
    "swimmer": ["root_x", "root_y", "root_rot"],
    "locomotion2d": ["root_x", "root_z", "root_rot"],
    "locomotion3d": ["root_free"],
    "gapcrosser": ["root_x", "root_z", "root_rot"],
}
WIDTH = {"swimmer": 4, "locomotion2d": 5, "locomotion3d": 13, "gapcrosser": 6}
CLIP = 10.0


def grown(name: str, seed: int) -> rb.Robot:
    rng = np.random.default_rng(seed)
    r = rb.seed_robot(name)
    for _ in range(3):
        r = rb.apply_skeleton(r, np.where(rb.skeleton_mask(r)[:, rb.ADD] & (rng.random(r.n_bodies) < 0.6), 1, 0))
    return rb.apply_attributes(r, rng.normal(0.0, 0.4, (r.n_bodies, 5)))


def model_of(robot: rb.Robot) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(robot_model_xml(robot, robot.spec))


@pytest.mark.parametrize("name", NAMES)
def test_one_kinematics_per_plane_built_once(name):
    kin = kinematics(name)
    assert type(kin) is KIND[name] and kin.plane == SPECS[name].plane and kin.spec is SPECS[name]
    assert kinematics(SPECS[name]) is kin
    assert kin.sim_width == sim_width(name) == WIDTH[name]
    assert kin.lead == (1 if name == "gapcrosser" else 0)


def test_an_unknown_plane_is_refused():
    with pytest.raises(ValueError, match="unknown plane 'yz'"):
        kinematics(replace(SWIMMER, name="sideways", plane="yz"))


@pytest.mark.parametrize("name", NAMES)
def test_root_joints_come_first_and_are_world_coordinates(name):
    kin = kinematics(name)
    robot = grown(name, 1)
    model = model_of(robot)
    assert [j.name for j in kin.root_joints] == ROOT_JOINTS[name]
    assert [model.joint(k).name for k in range(len(kin.root_joints))] == ROOT_JOINTS[name]
    first_hinge = len(kin.root_joints)
    assert model.jnt_qposadr[first_hinge] == kin.root_nq and model.jnt_dofadr[first_hinge] == kin.root_nv
    assert model.nq == kin.root_nq + robot.n_bodies - 1 and model.nv == kin.root_nv + robot.n_bodies - 1
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    data.qpos[:] = model.qpos0 + rng.uniform(-0.3, 0.3, model.nq)
    if kin.root_nq == 7:
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
    mujoco.mj_forward(model, data)
    root = data.xpos[1]  # body b0
    x, y = kin.root_xy(data.qpos)
    assert x == pytest.approx(root[0], abs=1e-12) and y == pytest.approx(root[1], abs=1e-12)
    if kin.height_index is None:
        assert not kin.grounded
    else:
        assert kin.grounded and data.qpos[kin.height_index] == pytest.approx(root[2], abs=1e-12)
    bones = rb.bone_vectors(robot)
    off_plane = ({0, 1, 2} - set(kin.offset_axes)).pop()
    assert (bones[:, off_plane] == 0).all() and np.abs(bones[1:, list(kin.offset_axes)]).sum() > 0


def _by_name(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> tuple[np.ndarray, np.ndarray]:
    j = model.joint(name)
    q = data.qpos[j.qposadr[0] : j.qposadr[0] + (7 if j.type[0] == 0 else 1)]
    v = np.clip(data.qvel[j.dofadr[0] : j.dofadr[0] + (6 if j.type[0] == 0 else 1)], -CLIP, CLIP)
    return q, v


@pytest.mark.parametrize("name", NAMES)
def test_observed_simulation_features_follow_the_plane(name):
    """The root's row and a limb's row, written out from the joints' names."""
    robot = grown(name, 2)
    env = RobotEnv(name, 1)
    env.reset([0], [robot], [3])
    rng = np.random.default_rng(4)
    for _ in range(5):
        env.step([0], rng.uniform(-1, 1, (1, env.max_nodes)))
    model, data = env.slot_data(0)
    nodes = env.observe([0])["nodes"][0]
    sim = nodes[:, 4 : 4 + env.sim_width].astype(np.float64)
    o = kinematics(name).lead
    limb_q, limb_v = _by_name(model, data, "j1")
    if name == "swimmer":
        (xq, xv), (yq, yv), (rq, rv) = (_by_name(model, data, k) for k in ("root_x", "root_y", "root_rot"))
        root = [rq[0], xv[0], yv[0], rv[0]]
        limb = [limb_q[0], limb_v[0], 0, 0]
    elif name == "locomotion3d":
        q, v = _by_name(model, data, "root_free")
        root = [q[2], *q[3:7], *v, 0, 0]
        limb = [0] * 11 + [limb_q[0], limb_v[0]]
    else:
        (xq, xv), (zq, zv), (rq, rv) = (_by_name(model, data, k) for k in ("root_x", "root_z", "root_rot"))
        root = [rq[0], zq[0], rv[0], zv[0], xv[0]]
        limb = [limb_q[0], 0, limb_v[0], 0, 0]
        if o:
            assert sim[0, 0] == pytest.approx(math.fmod(xq[0] / 3.2, 1.0), abs=1e-6)
    np.testing.assert_allclose(sim[0, o:], root, atol=1e-5)
    np.testing.assert_allclose(sim[1, o:], limb, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_simulation_feature_bounds(name):
    kin = kinematics(name)
    lo, hi = kin.sim_bounds(CLIP)
    assert lo.shape == hi.shape == (2, kin.sim_width) and lo.dtype == np.float32
    np.testing.assert_array_equal(lo, -hi)
    o = kin.lead
    if o:
        assert (hi[:, 0] == 1).all()  # the phase
    kinds = [kind for kind, _ in kin.root_features]
    for col, (kind, k) in enumerate(kin.root_features):
        want = CLIP if kind == "v" else 1.0 if k in kin.unit_q else np.inf
        assert hi[0, o + col] == want
    assert hi[0, o + len(kinds) :].tolist() == [1.0] * (kin.width - len(kinds))  # always 0
    cq, cv = kin.hinge_columns
    assert hi[1, o + cq] == np.inf and hi[1, o + cv] == CLIP
    assert sorted(hi[1, o:]).count(1.0) == kin.width - 2
    assert kinds.count("v") == kin.root_nv  # every root velocity is observed
    if name == "locomotion3d":
        assert hi[0, 1:5].tolist() == [1.0] * 4  # the quaternion


def test_start_placement_only_moves_the_3d_root():
    q = np.array([0.1, -0.2, 0.9, 1.0, 0.1, -0.1, 0.05, 0.3])
    p = q.copy()
    kinematics("locomotion3d").place_root(p)
    assert p[2] == SPECS["locomotion3d"].reset_root_z and np.linalg.norm(p[3:7]) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_array_equal(p[[0, 1, 7]], q[[0, 1, 7]])
    for name in ("swimmer", "locomotion2d", "gapcrosser"):
        p = q[:5].copy()
        kinematics(name).place_root(p)
        np.testing.assert_array_equal(p, q[:5])


def _quat_about_x(deg: float) -> list[float]:
    h = math.radians(deg) / 2
    return [math.cos(h), math.sin(h), 0.0, 0.0]


def test_healthy_tests_read_the_planes_coordinates():
    l2d = kinematics("locomotion2d")
    rows = np.array([
        [0.0, 1.25, 0.0],  # upright at the start height
        [5.0, 1.25, math.radians(19.0)],
        [0.0, 1.25, math.radians(-21.0)],  # leaning past 20 degrees
        [0.0, 0.69, 0.0],  # below min_height 0.7
        [0.0, 2.01, 0.0],  # above max_height 2
    ])
    assert l2d.healthy(rows).tolist() == [True, True, False, False, False]
    assert kinematics("gapcrosser").healthy(rows).tolist() == [True, True, False, False, False]
    assert kinematics("gapcrosser").healthy(np.array([[0.0, 0.95, 0.0]])).tolist() == [False]  # min 1.0
    ant = kinematics("locomotion3d")
    rows = np.array([
        [0.0, 0.0, 0.4, *_quat_about_x(0.0)],
        [0.0, 0.0, 0.4, *_quat_about_x(55.0)],
        [0.0, 0.0, 0.4, *_quat_about_x(65.0)],  # tilted past 60 degrees
        [0.0, 0.0, 2.1, *_quat_about_x(0.0)],  # above max_height 2
        [0.0, 0.0, -0.1, *_quat_about_x(0.0)],  # below min_height 0
    ])
    assert ant.healthy(rows).tolist() == [True, True, False, False, False]
    wild = np.array([[1e3, -1e3, 40.0], [0.0, 0.0, -40.0]])
    assert kinematics("swimmer").healthy(wild).tolist() == [True, True]  # nothing to fall over


@pytest.mark.parametrize("name", NAMES)
def test_tracking_camera_and_view_angles(name):
    kin = kinematics(name)
    model = model_of(rb.seed_robot(name))
    cam = model.camera("track")
    np.testing.assert_allclose(cam.pos, [float(v) for v in kin.track_camera[0].split()])
    assert model.cam_bodyid[cam.id] == 1  # in the root body
    azimuth, elevation = kin.view_angles
    assert azimuth == 90.0 and -90.0 < elevation < 0.0


@pytest.mark.parametrize("name", NAMES)
def test_side_view_and_ground_of_the_pictures(name):
    kin, spec = kinematics(name), SPECS[name]
    assert kin.vertical == (name in ("locomotion2d", "gapcrosser"))  # the line drawing's side view
    assert kin.vertical <= kin.grounded
    assert spec.ground_height == (0.5 if name == "gapcrosser" else 0.0)  # the terrain's top, else the floor
