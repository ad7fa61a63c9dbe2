"""The robot setup against Transform2Act (github Khrylx/Transform2Act, commit 23c5f0a).

Every expected number here is read from Transform2Act's files (the comment names the file and
line), or measured on them where said, never computed with edison's own code.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from edison.tasks.robots import body as rb
from edison.tasks.robots.env import RobotEnv
from edison.tasks.robots.mjcf import build_model
from edison.tasks.robots.specs import GAPCROSSER, SPECS, GapTerrain

# -- Transform2Act's numbers ------------------------------------------------------------------------
# assets/mujoco_envs/gap.xml, line 39: <hfield name="floor" size="32 32 2 0.1" file=".../gap_terrain.png"/>
T2A_HFIELD_SIZE = (32.0, 32.0, 2.0, 0.1)
# assets/mujoco_envs/gap.xml, lines 16-17: geoms floor1 and floor2, type hfield, pos "17 0 -1.5", "49 0 -1.5"
T2A_HFIELD_X = (17.0, 49.0)
T2A_HFIELD_Z = -1.5
# assets/mujoco_terrains/gap_terrain.png (496 x 369 RGBA, every row the same): the red channel of a row,
# as (value, run length) from column 0; MuJoCo builds the height field from this channel scaled to [0, 1].
T2A_IMAGE_RED_RUNS = (
    (0, 6), (28, 1), (246, 17), (46, 1), (0, 6), (55, 1), (246, 16), (245, 1), (17, 1), (0, 6), (98, 1),
    (246, 16), (229, 1), (0, 7), (139, 1), (246, 16), (203, 1), (0, 7), (176, 1), (246, 16), (170, 1),
    (0, 7), (207, 1), (246, 16), (132, 1), (0, 7), (232, 1), (246, 16), (90, 1), (0, 6), (22, 1),
    (246, 17), (50, 1), (0, 6), (50, 1), (246, 17), (22, 1), (0, 6), (85, 1), (246, 16), (233, 1),
    (0, 7), (128, 1), (246, 16), (210, 1), (0, 7), (168, 1), (246, 16), (180, 1), (0, 7), (201, 1),
    (246, 16), (139, 1), (0, 7), (227, 1), (246, 16), (98, 1), (0, 6), (13, 1), (244, 1), (246, 16),
    (58, 1), (0, 6), (43, 1), (246, 17), (31, 1), (0, 6), (74, 1), (246, 16), (238, 1), (0, 7),
    (118, 1), (246, 16), (215, 1), (0, 7), (158, 1), (246, 16), (186, 1), (0, 7), (192, 1), (246, 16),
)
# Measured on Transform2Act's gap.xml terrain (the two hfield geoms above loaded with the PNG in MuJoCo),
# by vertical rays (mj_ray) every 1 mm at y = 0.013: (x where the ground first is lower, width) of every
# stretch ahead of x = 0 lower than just below the top (z < 0.499), than mid-depth (z < -0.5) and than
# just above the bottom (z < -1.499).
T2A_LIP_GAPS = (
    (0.774, 1.293), (4.007, 1.291), (7.239, 1.163), (10.471, 1.164), (13.704, 1.163), (16.808, 1.097),
    (20.039, 1.099), (23.271, 1.099), (26.504, 1.098), (29.736, 1.099), (32.968, 1.099), (36.201, 1.097),
    (39.306, 1.096), (42.536, 1.099), (45.768, 1.099), (49.001, 1.098), (52.039, 1.293), (55.271, 1.293),
    (58.504, 1.292), (61.736, 1.285), (64.968, 1.164), (68.201, 1.163), (71.306, 1.290), (74.536, 1.293),
    (77.768, 1.293),
)
T2A_MID_GAPS = (
    (0.939, 0.946), (4.145, 0.964), (7.341, 0.991), (10.552, 1.002), (13.775, 0.993), (16.997, 0.836),
    (20.222, 0.833), (23.441, 0.822), (26.648, 0.810), (29.843, 0.824), (33.053, 0.832), (36.274, 0.835),
    (39.495, 0.837), (42.720, 0.834), (45.941, 0.827), (49.001, 0.964), (52.222, 0.946), (55.441, 0.944),
    (58.648, 0.960), (61.843, 0.989), (65.053, 1.000), (68.274, 0.998), (71.495, 0.977), (74.720, 0.951),
    (77.941, 0.944),
)
T2A_BOTTOM_GAPS = (
    (1.033, 0.776), (4.265, 0.776), (7.497, 0.648), (10.729, 0.648), (13.961, 0.648), (17.065, 0.583),
    (20.297, 0.583), (23.530, 0.582), (26.762, 0.582), (29.994, 0.582), (33.226, 0.583), (36.459, 0.582),
    (39.562, 0.583), (42.794, 0.583), (46.027, 0.582), (49.065, 0.776), (52.297, 0.776), (55.530, 0.776),
    (58.762, 0.776), (61.994, 0.648), (65.226, 0.648), (68.459, 0.647), (71.562, 0.776), (74.794, 0.776),
    (78.027, 0.776),
)
# The same rays: ground height at x (None: the ray hits nothing, no ground).
T2A_RAY_HEIGHTS = (
    (-15.5, None), (-14.99, -1.5), (0.0, 0.5), (0.5, 0.5), (0.774, 0.4987), (0.8, 0.3745), (0.9, -0.1034),
    (1.0, -1.1545), (1.4, -1.5), (2.0, 0.3365), (2.06, 0.4837), (2.1, 0.5), (17.0, -0.5528), (33.3, -1.5),
    (48.99, 0.5), (49.05, -1.2854), (80.9, 0.5), (81.5, None),
)
# design_opt/envs/gap.py, line 212: phase_ob = qpos[0] / 3.2 - int(qpos[0] / 3.2)
T2A_PHASE_PERIOD = 3.2
# assets/mujoco_envs/gap.xml and hopper.xml, line 17/20: root body at z 1.25, rootz slide with ref 1.25
T2A_ROOT_Z = 1.25
# design_opt/envs/hopper.py and gap.py, lines 278-279 / 292-293: qpos, qvel += U(-0.005, 0.005)
T2A_PLANAR_NOISE = 0.005
# design_opt/envs/gap.py, line 309: qpos[1] += 0.05 until no contact with a ground geom (line 298: at execution)
T2A_GAP_RAISE = 0.05
# design_opt/envs/ant.py, lines 284-290 and swimmer.py, lines 271-272: U(-0.1, 0.1) noise; the ant's
# root z is then set to 0.4 (env_specs init_height, default True)
T2A_WIDE_NOISE = 0.1
T2A_ANT_ROOT_Z = 0.4
# Seed hinge axes of the limbs, in the order of the seed files' bodies 1, 2, ...:
# assets/mujoco_envs/ant.xml, lines 21, 25, 29, 33; hopper.xml line 24 and gap.xml line 25; swimmer.xml line 23.
T2A_SEED_AXES = {
    "locomotion3d": (
        (-0.707107, 0.707107, 0.0), (-0.707107, -0.707107, 0.0), (0.707107, -0.707107, 0.0), (0.707107, 0.707107, 0.0),
    ),
    "locomotion2d": ((0.0, -1.0, 0.0),),
    "gapcrosser": ((0.0, -1.0, 0.0),),
    "swimmer": ((0.0, 0.0, 1.0),),
}
# khrylib/robot/xml_robot.py, lines 519-524: a new child is a deep copy of its parent's body node (joint
# included); line 57 reads the joint's axis from that node, and no config tunes it (design_opt/cfg/*.yml:
# joint_params: {}), so every body keeps the axis of the seed limb it grew from.


def _image_red() -> np.ndarray:
    return np.concatenate([np.full(n, v, dtype=np.float64) for v, n in T2A_IMAGE_RED_RUNS])


def _ray_height(model: mujoco.MjModel, data: mujoco.MjData, x: float, y: float = 0.013) -> float | None:
    """Height of the first thing a vertical ray at (x, y) hits (off y = 0: rays along a row line
    of a height field can slip between its triangles)."""
    gid = np.zeros(1, dtype=np.int32)
    d = mujoco.mj_ray(model, data, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
    return None if d < 0 else 5.0 - d


def _terrain_only(model: mujoco.MjModel) -> mujoco.MjData:
    """Data with the robot moved far ahead of the terrain (x + 300), so rays see only the ground."""
    data = mujoco.MjData(model)
    data.qpos[0] = 300.0
    mujoco.mj_forward(model, data)
    return data


def _reaching_down(name: str) -> rb.Robot:
    """Two children added under every body that may add, all bones straight down at full length:
    at qpos0 the limbs reach below z = 0."""
    robot = rb.seed_robot(name)
    for _ in range(2):
        robot = rb.apply_skeleton(robot, rb.skeleton_mask(robot)[:, rb.ADD].astype(np.int64))
    u = np.array([b.attrs for b in robot.bodies])
    u[:, rb.OFFSET_A], u[:, rb.OFFSET_B] = 0.0, -1.0
    act = np.where(rb.attribute_mask(robot), u - np.array([b.attrs for b in robot.bodies]), 0.0)
    return rb.apply_attributes(robot, act)


def _grown(name: str, seed: int) -> rb.Robot:
    """A random design: five skeleton steps of random allowed moves, five random attribute steps."""
    rng = np.random.default_rng(seed)
    robot = rb.seed_robot(name)
    for _ in range(5):
        mask = rb.skeleton_mask(robot)
        acts = [int(rng.choice(np.flatnonzero(m))) for m in mask]
        robot = rb.apply_skeleton(robot, acts)
    for _ in range(5):
        robot = rb.apply_attributes(robot, rng.normal(0.0, 0.6, (robot.n_bodies, rb.N_ATTRS)))
    return robot


# -- 1. Gap Crosser terrain ----------------------------------------------------------------------------
def test_gap_terrain_height_field_matches_t2a_file():
    t = GAPCROSSER.terrain
    assert (t.half_x, t.relief, t.base) == T2A_HFIELD_SIZE[0:1] + T2A_HFIELD_SIZE[2:]
    assert t.copies_x == T2A_HFIELD_X and t.z == T2A_HFIELD_Z
    red = _image_red()
    assert red.size == t.ncol == 496
    want = red / red.max()  # MuJoCo scales the image to [0, 1]
    got = t.profile()
    flat = (red == 0) | (red == 246)
    assert np.abs(got[flat] - want[flat]).max() < 1e-4  # pits and tops (to 0.2 mm)
    assert np.abs(got - want).max() < 3.0 / 246  # the lips to a 3/246 of the relief (6 mm)
    # the rows keep the image's spacing (369 rows over 64 m) and put a row line at y = 0
    assert t.half_y * 2 / (t.nrow - 1) == pytest.approx(2 * T2A_HFIELD_SIZE[1] / 368)
    assert t.nrow % 2 == 1


def test_gap_terrain_profile_matches_t2a_geometry():
    t = GAPCROSSER.terrain
    assert t.x_start == pytest.approx(T2A_HFIELD_X[0] - T2A_HFIELD_SIZE[0])  # -15
    assert t.x_end == pytest.approx(T2A_HFIELD_X[1] + T2A_HFIELD_SIZE[0])  # 81
    assert (t.bottom, t.top) == (T2A_HFIELD_Z, T2A_HFIELD_Z + T2A_HFIELD_SIZE[2])  # -1.5, 0.5
    for level, want in ((t.top - 1e-3, T2A_LIP_GAPS), (-0.5, T2A_MID_GAPS), (t.bottom + 1e-3, T2A_BOTTOM_GAPS)):
        got = [(a, b - a) for a, b in t.gaps(level) if a > 0]
        assert len(got) == len(want)
        np.testing.assert_allclose(np.array(got), np.array(want), atol=0.012)
    lip = [w for _, w in T2A_LIP_GAPS]
    assert min(lip) > 1.09 and max(lip) < 1.30  # "about 1.16-1.29 m wide at the lip"
    assert T2A_LIP_GAPS[0][0] == pytest.approx(0.78, abs=0.01)  # the first lip ahead of the start


def test_gap_terrain_model_has_ground_where_the_profile_says():
    m = build_model(rb.seed_robot(GAPCROSSER), GAPCROSSER)
    d = _terrain_only(m)
    for x, want in T2A_RAY_HEIGHTS:
        got = _ray_height(m, d, x)
        if want is None:
            assert got is None, x
        else:
            assert got == pytest.approx(want, abs=0.02), x
    t = GAPCROSSER.terrain
    xs = np.linspace(t.x_start + 0.01, t.x_end - 0.01, 1500)
    got = np.array([_ray_height(m, d, x, y) for x in xs for y in (0.013, -0.4)]).reshape(-1, 2)
    np.testing.assert_allclose(got[:, 0], t.height(xs), atol=1e-6)
    np.testing.assert_allclose(got[:, 1], t.height(xs), atol=1e-6)


def test_gap_start_and_phase_fit_the_terrain():
    t = GAPCROSSER.terrain
    # the robot starts on the ground, 0.77 m before the first lip, as in Transform2Act
    assert t.height(np.array([0.0]))[0] == t.top
    first = next(a for a, _ in t.gaps() if a > 0)
    assert first == pytest.approx(T2A_LIP_GAPS[0][0], abs=0.01)
    # the seed needs no raise: its foot (z 0.55) is above the ground
    env = RobotEnv("gapcrosser", 1)
    env.reset([0], [rb.seed_robot("gapcrosser")], [0])
    assert abs(env.slot_data(0)[1].qpos[1] - T2A_ROOT_Z) <= T2A_PLANAR_NOISE
    # the phase is Transform2Act's x / 3.2 - int(x / 3.2), also behind the start
    assert GAPCROSSER.phase_period == T2A_PHASE_PERIOD
    for x in (-4.1, -0.002, 0.0, 0.001, 1.5, 7.0, 40.3):
        env.reset([0], [rb.seed_robot("gapcrosser")], [0])
        model, data = env.slot_data(0)
        data.qpos[0] = x
        env.step([0], np.zeros((1, env.max_nodes)))
        xq = float(data.qpos[0])
        phase = env.observe([0])["nodes"][0, :2, 4]
        np.testing.assert_allclose(phase, xq / T2A_PHASE_PERIOD - int(xq / T2A_PHASE_PERIOD), atol=1e-6)


# -- 3. reset ----------------------------------------------------------------------------------------
def _touches_ground(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
    return bool((model.geom_bodyid[data.contact.geom[: data.ncon]] == 0).any())


@pytest.mark.parametrize("name", sorted(SPECS))
def test_initial_root_height_follows_t2a(name):
    designs = [rb.seed_robot(name), _grown(name, 1), _grown(name, 2)]
    if SPECS[name].plane == "xz":
        designs.append(_reaching_down(name))
    env = RobotEnv(name, len(designs))
    env.reset(list(range(len(designs))), designs, list(range(11, 11 + len(designs))))
    for slot in range(len(designs)):
        sim = env.slot_data(slot)
        assert sim is not None, env.slot_error(slot)
        model, data = sim
        q = data.qpos
        if name == "locomotion2d":  # hopper: no raise, the root at 1.25 plus the noise
            assert abs(q[1] - T2A_ROOT_Z) <= T2A_PLANAR_NOISE
        elif name == "gapcrosser":  # raised in 0.05 steps until clear of the ground
            k = round((q[1] - T2A_ROOT_Z) / T2A_GAP_RAISE)
            assert k >= 0 and abs(q[1] - T2A_ROOT_Z - k * T2A_GAP_RAISE) <= T2A_PLANAR_NOISE + 1e-9
            assert not _touches_ground(model, data)
            if k:
                d2 = mujoco.MjData(model)
                d2.qpos[:] = q
                d2.qpos[1] -= T2A_GAP_RAISE
                mujoco.mj_forward(model, d2)
                assert _touches_ground(model, d2)
        elif name == "locomotion3d":  # ant: root z 0.4 after the noise
            assert q[2] == T2A_ANT_ROOT_Z
            assert np.abs(q[:2] - model.qpos0[:2]).max() <= T2A_WIDE_NOISE
        else:  # swimmer: the noise only
            assert np.abs(q - model.qpos0).max() <= T2A_WIDE_NOISE
            assert np.abs(data.qvel).max() <= T2A_WIDE_NOISE
    if SPECS[name].plane == "xz":  # the last design reaches below the ground at qpos0
        assert rb.body_starts(designs[-1])[:, 2].min() < 0.0
        if name == "gapcrosser":
            assert env.slot_data(len(designs) - 1)[1].qpos[1] > T2A_ROOT_Z + 1.0


# -- 2. hinge axes -------------------------------------------------------------------------------------
def _t2a_axes(robot: rb.Robot) -> np.ndarray:
    """Transform2Act's rule: each body's axis is its seed limb's (walk up to the root's child)."""
    seed = np.array(T2A_SEED_AXES[robot.spec_name])
    seed = seed / np.linalg.norm(seed, axis=1, keepdims=True)  # MuJoCo normalises the axis
    out = np.zeros((robot.n_bodies, 3))
    for i in range(1, robot.n_bodies):
        j = i
        while robot.bodies[j].parent != 0:
            j = robot.bodies[j].parent
        out[i] = seed[robot.children[0].index(j)]
    return out


@pytest.mark.parametrize("name", sorted(SPECS))
def test_hinge_axes_follow_t2a(name):
    spec = SPECS[name]
    robots = [rb.seed_robot(name)]
    robot = rb.seed_robot(name)
    rng = np.random.default_rng(5)
    for _ in range(3):  # children added everywhere allowed, then attributes changed
        robot = rb.apply_skeleton(robot, rb.skeleton_mask(robot)[:, rb.ADD].astype(np.int64))
        robots.append(robot)
        robot = rb.apply_attributes(robot, rng.normal(0.0, 0.7, (robot.n_bodies, rb.N_ATTRS)))
        robots.append(robot)
    robots += [_grown(name, 3), _grown(name, 4)]
    for r in robots:
        want = _t2a_axes(r)
        np.testing.assert_allclose(rb.hinge_axes(r), want, atol=1e-12)
        m = build_model(r, spec)
        for i in range(1, r.n_bodies):
            got = m.jnt_axis[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}")]
            np.testing.assert_allclose(got, want[i], atol=1e-9)
    if name == "locomotion3d":  # after attribute changes the axis is no longer across the bone
        bones = rb.bone_vectors(robots[-1])
        axes = rb.hinge_axes(robots[-1])
        assert np.abs(np.einsum("ij,ij->i", axes[1:], bones[1:])).max() > 0.05



# -- 10. pictures --------------------------------------------------------------------------------------
# Rendering runs in a fresh interpreter (as in test_show.py): MuJoCo cannot make a render context in a
# process where one already failed.
PICTURE_SCRIPT = r"""
import json, math, sys
import numpy as np
import mujoco
from edison.tasks.robots import body as rb
from edison.tasks.robots.env import RobotEnv, frame_view, robot_model_xml, start_pose
from edison.tasks.robots.render import RENDER_HEIGHT, RENDER_WIDTH, broken
from edison.tasks.robots.task import RobotTask

H, W = RENDER_HEIGHT, RENDER_WIDTH

def big(name):
    rng = np.random.default_rng(7)
    r = rb.seed_robot(name)
    for _ in range(5):
        r = rb.apply_skeleton(r, rb.skeleton_mask(r)[:, rb.ADD].astype(np.int64))
    return rb.apply_attributes(r, rng.normal(0.0, 0.8, (r.n_bodies, rb.N_ATTRS)))

def robot_pixels(model, data, camera):
    with mujoco.Renderer(model, H, W) as r:
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=camera)
        seg = r.render()
    geom = (seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (seg[:, :, 0] >= 0)
    ids = np.where(geom, seg[:, :, 0], 0)
    robot = geom & (model.geom_bodyid[ids] != 0)
    border = robot[0].any() or robot[-1].any() or robot[:, 0].any() or robot[:, -1].any()
    return int(robot.sum()), bool(border), int(len(np.unique(ids[robot])))

def free(lookat, distance, az, el):
    c = mujoco.MjvCamera()
    c.type = mujoco.mjtCamera.mjCAMERA_FREE
    c.lookat[:] = lookat
    c.distance, c.azimuth, c.elevation = distance, az, el
    return c

out = {}
for name in ("gapcrosser", "locomotion2d", "locomotion3d", "swimmer"):
    task = RobotTask(name, render="mujoco")
    r = big(name)
    img = task.render_design(r)  # the design picture itself, and its pose and camera here
    model = mujoco.MjModel.from_xml_string(robot_model_xml(r, task.spec))
    data = mujoco.MjData(model)
    start_pose(model, data, task.spec)
    pic = robot_pixels(model, data, free(*frame_view(model, data, task.spec, W / H)))
    env = RobotEnv(name, 1)
    env.reset([0], [r], [0])
    rng = np.random.default_rng(0)
    shows = []
    for t in range(30):  # the animation's camera follows the robot
        cam = mujoco.MjvCamera()
        env.frame_camera(0, cam, W / H)
        if t % 10 == 0:
            shows.append(robot_pixels(*env.slot_data(0), cam))
        res = env.step([0], rng.uniform(-1, 1, (1, env.max_nodes)))
        if res.terminated[0] or res.truncated[0]:
            break
    out[name] = {"bodies": r.n_bodies, "picture": pic, "show": shows, "shape": list(img.shape)}

# a known scene: the Gap Crosser seed on Transform2Act's ground, its first gap at x 0.774 .. 2.067
task = RobotTask("gapcrosser", render="mujoco")
seed = rb.seed_robot("gapcrosser")
img = task.render_design(seed).astype(np.float64)
model = mujoco.MjModel.from_xml_string(robot_model_xml(seed, task.spec))
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
lookat, dist, az, el = frame_view(model, data, task.spec, W / H)
with mujoco.Renderer(model, H, W) as rr:
    rr.enable_depth_rendering()
    rr.update_scene(data, camera=free(lookat, dist, az, el))
    depth = rr.render()
a, e = math.radians(az), math.radians(el)
fwd = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
right = np.array([math.sin(a), -math.cos(a), 0.0])
up = np.cross(right, fwd)
ty = math.tan(math.radians(model.vis.global_.fovy) / 2)
tx = ty * W / H
cam = lookat - dist * fwd
def pixel(p):
    d = np.asarray(p) - cam
    z = d @ fwd
    u = W / 2 + (d @ right) / z / tx * W / 2
    v = H / 2 - (d @ up) / z / ty * H / 2
    return int(v), int(u), float(z)
points = {}
for label, x in (("ground", 0.4), ("gap", 1.42), ("ground_after", 2.6)):
    v, u, z = pixel([x, 0.0, 0.5])
    points[label] = {"inside": bool(0 <= v < H and 0 <= u < W), "depth": float(depth[v, u]), "z": z,
                     "brightness": float(img[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2].mean())}
out["gap_scene"] = points
out["gl"] = broken()
print(json.dumps(out))
"""


def _run_pictures() -> dict:
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    proc = subprocess.run([sys.executable, "-c", PICTURE_SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    if proc.returncode != 0:
        if "OpenGL" in proc.stderr or "EGL" in proc.stderr or "GL" in proc.stderr.splitlines()[-1]:
            pytest.skip(f"no MuJoCo offscreen rendering here: {proc.stderr.splitlines()[-1]}")
        raise AssertionError(proc.stderr)
    return json.loads(proc.stdout.splitlines()[-1])


def test_pictures_frame_grown_robots_and_show_a_gap():
    out = _run_pictures()
    for name in ("gapcrosser", "locomotion2d", "locomotion3d", "swimmer"):
        o = out[name]
        assert o["shape"] == [240, 320, 3]
        n_pixels, on_border, n_geoms = o["picture"]
        # a fully grown design: every body in the design picture, none cut by the frame
        assert on_border is False and n_geoms >= 0.8 * o["bodies"] and n_pixels > 500, (name, o)
        for n_pixels, on_border, _ in o["show"]:  # the animation follows the robot
            assert on_border is False and n_pixels > 200, (name, o)
    gap = out["gap_scene"]
    assert all(p["inside"] for p in gap.values())
    # on the ground the view ray stops at the top surface; at the gap it goes on into the pit
    for label in ("ground", "ground_after"):
        assert gap[label]["depth"] == pytest.approx(gap[label]["z"], rel=0.03)
    assert gap["gap"]["depth"] > gap["gap"]["z"] + 0.5
    assert gap["gap"]["brightness"] < min(gap["ground"]["brightness"], gap["ground_after"]["brightness"])  # a dark pit


def test_line_drawing_shows_the_gaps():
    from edison.tasks.robots.render import _BACKGROUND, _GROUND, draw_robot

    img = draw_robot(rb.seed_robot("gapcrosser"))
    row = img[-1]  # the bottom row crosses ground and pits
    ground = (row == _GROUND).all(axis=1)
    pit = (row == _BACKGROUND).all(axis=1)
    assert ground.sum() > 50 and pit.sum() > 20
    # the seed stands on the ground: the column under its foot is ground at the bottom
    robot = ~(img == _BACKGROUND).all(axis=2) & ~(img == _GROUND).all(axis=2)
    cols = np.flatnonzero(robot.any(axis=0))
    assert cols.size and ground[cols].all()
