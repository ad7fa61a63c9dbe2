"""Export of robot designs: standalone MJCF files and the Gymnasium environment."""

from __future__ import annotations

import json
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import gymnasium
import pytest
from gymnasium.utils.env_checker import check_env

from edison.core.task import DesignError
from edison.gym import ENV_IDS, RobotDesignEnv, register_envs
from edison.tasks.robots import body as rb
from edison.tasks.robots import mjcf
from edison.tasks.robots.export import export_mjcf, load_best_design, standalone_mjcf
from edison.tasks.robots.specs import SPECS

TASKS = sorted(SPECS)
ID_OF = {task: env_id for env_id, task in ENV_IDS.items()}


def grown(name: str, seed: int = 0) -> rb.Robot:
    """A design a few moves away from the seed: every allowed add, a random step, new attributes."""
    rng = np.random.default_rng(seed)
    r = rb.seed_robot(name)
    r = rb.apply_skeleton(r, rb.skeleton_mask(r)[:, rb.ADD].astype(np.int64))
    mask = rb.skeleton_mask(r)
    r = rb.apply_skeleton(r, np.array([rng.choice(np.flatnonzero(m)) for m in mask], dtype=np.int64))
    return rb.apply_attributes(r, rng.normal(0.0, 0.3, (r.n_bodies, rb.N_ATTRS)))


def make_run(root: Path, robot: rb.Robot, task: str | None = None, task_args: dict | None = None) -> Path:
    """A run folder as training leaves it: config.json and designs/best_1.json."""
    run = root / "run"
    (run / "designs").mkdir(parents=True)
    cfg = {"task": task or robot.spec_name, "task_args": task_args or {}, "seed": 0}
    (run / "config.json").write_text(json.dumps(cfg))
    entry = {
        "rank": 1,
        "eval_return": 123.5,
        "buffer_value": 100.25,
        "description": f"{robot.n_bodies} bodies, depth {max(b.depth for b in robot.bodies)}",
        "design": rb.to_json(robot),
    }
    (run / "designs" / "best_1.json").write_text(json.dumps(entry))
    return run


# -- MJCF ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", TASKS)
def test_exported_mjcf_loads_alone_and_matches_the_model(name, tmp_path):
    robot = grown(name)
    run = make_run(tmp_path, robot)
    out = export_mjcf(run, tmp_path / "out" / "robot.xml")
    assert out == tmp_path / "out" / "robot.xml" and out.is_file()
    text = out.read_text()
    assert text.startswith("<!--") and f"task: {name}" in text and "bodies, depth" in text
    assert [p.name for p in out.parent.iterdir()] == ["robot.xml"]  # no temporary left behind

    got = mujoco.MjModel.from_xml_path(str(out))
    want = mjcf.build_model(robot, SPECS[name])
    n = robot.n_bodies
    assert got.nbody == want.nbody == n + 1
    assert got.njnt == want.njnt and got.nu == want.nu == n - 1
    for i in range(n):
        assert mujoco.mj_id2name(got, mujoco.mjtObj.mjOBJ_BODY, i + 1) == f"b{i}"
    for i in range(1, n):
        assert mujoco.mj_name2id(got, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}") >= 0
        assert mujoco.mj_name2id(got, mujoco.mjtObj.mjOBJ_ACTUATOR, f"m{i}") >= 0
    np.testing.assert_allclose(got.actuator_gear[:, 0], want.actuator_gear[:, 0], rtol=1e-10)
    dg, dw = mujoco.MjData(got), mujoco.MjData(want)
    mujoco.mj_kinematics(got, dg)
    mujoco.mj_kinematics(want, dw)
    np.testing.assert_allclose(dg.xpos, dw.xpos, atol=1e-9)
    if name == "gapcrosser":
        assert mujoco.mj_name2id(got, mujoco.mjtObj.mjOBJ_GEOM, "terrain1") >= 0
        np.testing.assert_allclose(got.hfield_data, want.hfield_data)

    # the "start" keyframe: robots raised at reset (Gap Crosser) start clear of the ground
    assert got.nkey == 1
    mujoco.mj_resetDataKeyframe(got, dg, 0)
    mujoco.mj_forward(got, dg)
    if SPECS[name].reset_raise_until_free:
        assert not (got.geom_bodyid[dg.contact.geom[: dg.ncon]] == 0).any()
    else:
        np.testing.assert_allclose(dg.qpos, got.qpos0)


@pytest.mark.parametrize("name", TASKS)
def test_one_start_pose_for_episodes_and_the_keyframe(name):
    """The exported keyframe is the env's start pose without noise; an episode starts from the
    same function with its seed's noise (3D: the root at its reset height either way)."""
    from edison.tasks.robots.env import RobotEnv, robot_model_xml, start_pose
    from edison.tasks.robots.export import start_qpos

    spec, robot = SPECS[name], grown(name, 4)
    model = mujoco.MjModel.from_xml_string(robot_model_xml(robot, spec))
    data = mujoco.MjData(model)
    start_pose(model, data, spec)
    keyed = mujoco.MjModel.from_xml_string(standalone_mjcf(robot, spec))
    np.testing.assert_array_equal(keyed.key_qpos[0], data.qpos)
    np.testing.assert_array_equal(start_qpos(model, spec), data.qpos)
    assert not data.qvel.any()
    env = RobotEnv(name, 1)
    env.reset([0], [robot], [5])
    start_pose(model, data, spec, np.random.default_rng(5))
    np.testing.assert_array_equal(env.slot_data(0)[1].qpos, data.qpos)
    np.testing.assert_array_equal(env.slot_data(0)[1].qvel, data.qvel)
    if name == "locomotion3d":
        assert data.qpos[2] == keyed.key_qpos[0][2] == spec.reset_root_z


def test_numbers_are_written_one_way_in_models_and_headers():
    assert [mjcf.number(v) for v in (0.0, -0.0, 0.1, 1 / 3, 200, -1e-4, 1e20)] == [
        "0", "0", "0.1", "0.333333333333", "200", "-0.0001", "1e+20"]
    text = standalone_mjcf(rb.seed_robot("swimmer"))
    assert "steps of 0.01 s (control dt 0.04 s)" in text and 'timestep="0.01"' in text


def test_exported_mjcf_round_trips(tmp_path):
    robot = grown("locomotion2d", seed=3)
    out = export_mjcf(make_run(tmp_path, robot), tmp_path / "robot.xml")
    root = ET.parse(out).getroot()
    assert root.tag == "mujoco"
    bodies = root.findall(".//worldbody//body")
    motors = root.findall("./actuator/motor")
    assert [b.get("name") for b in bodies] == [f"b{i}" for i in range(robot.n_bodies)]
    assert len(motors) == robot.n_bodies - 1
    gears = [float(m.get("gear")) for m in motors]
    np.testing.assert_allclose(gears, rb.attribute_values(robot)[1:, rb.GEAR], rtol=1e-10)
    assert [m.get("joint") for m in motors] == [f"j{i}" for i in range(1, robot.n_bodies)]
    # the same text as writing it directly, apart from the header notes
    direct = standalone_mjcf(robot, SPECS["locomotion2d"])
    assert direct[direct.index("<mujoco") :] == out.read_text()[out.read_text().index("<mujoco") :]


def test_export_refuses_to_overwrite(tmp_path):
    run = make_run(tmp_path, grown("swimmer"))
    out = tmp_path / "robot.xml"
    out.write_text("keep me")
    with pytest.raises(FileExistsError, match="overwrite"):
        export_mjcf(run, out)
    assert out.read_text() == "keep me"
    export_mjcf(run, out, overwrite=True)
    assert mujoco.MjModel.from_xml_path(str(out)).nu == grown("swimmer").n_bodies - 1


def test_load_errors_say_what_is_wrong(tmp_path):
    robot = grown("locomotion2d")
    with pytest.raises(ValueError, match="no config.json"):
        load_best_design(tmp_path)
    run = make_run(tmp_path, robot)
    name, args, got = load_best_design(run)
    assert (name, args, got) == ("locomotion2d", {}, robot)
    with pytest.raises(DesignError, match="rank 2.*designs of rank 1"):
        load_best_design(run, rank=2)
    with pytest.raises(ValueError, match="rank must be"):
        load_best_design(run, rank=0)
    (run / "designs" / "best_1.json").write_text('{"design": {"spec": ')
    with pytest.raises(DesignError, match="not valid JSON"):
        load_best_design(run)
    (run / "designs" / "best_1.json").unlink()
    with pytest.raises(DesignError, match="no best designs yet"):
        export_mjcf(run, tmp_path / "x.xml")
    assert not (tmp_path / "x.xml").exists()

    other = tmp_path / "tetris"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"task": "tetris", "task_args": {}}))
    with pytest.raises(ValueError, match="not a robot task"):
        load_best_design(other)
    (other / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_best_design(other)


# -- Gymnasium ------------------------------------------------------------------------------------------
_render_ok: dict[str, bool] = {}


def _can_render() -> bool:
    if "ok" not in _render_ok:
        env = RobotDesignEnv("swimmer", render_mode="rgb_array", render_width=32, render_height=24)
        try:
            env.reset(seed=0)
            _render_ok["ok"] = env.render().shape == (24, 32, 3)
        except RuntimeError as err:
            assert "MUJOCO_GL" in str(err)
            _render_ok["ok"] = False
        finally:
            env.close()
    return _render_ok["ok"]


@pytest.mark.parametrize("name", TASKS)
def test_env_passes_the_gymnasium_checker(name):
    register_envs()
    robot = grown(name)
    env = gymnasium.make(ID_OF[name], design=robot)
    n = robot.n_bodies
    u = env.unwrapped
    assert env.observation_space.shape == (n * u.node_dim,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (n - 1,) and env.action_space.dtype == np.float32
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(u, skip_render_check=not _can_render())
    env.close()


def test_make_with_a_design_file_and_shapes(tmp_path):
    assert register_envs() == register_envs() == list(ENV_IDS)  # idempotent
    robot = grown("locomotion2d", seed=1)
    run = make_run(tmp_path, robot)
    path = run / "designs" / "best_1.json"
    env = gymnasium.make("edison/Locomotion2D-v0", design=str(path))
    assert env.unwrapped.robot == robot
    f = env.unwrapped.node_dim
    obs, info = env.reset(seed=5)
    assert obs.shape == (robot.n_bodies * f,) and obs.dtype == np.float32
    nodes = obs.reshape(robot.n_bodies, f)
    np.testing.assert_array_equal(nodes[:, -rb.N_ATTRS :], rb.attribute_obs(robot))  # design values
    obs, reward, terminated, truncated, info = env.step(np.zeros(robot.n_bodies - 1, dtype=np.float32))
    parts = ("reward_forward", "reward_alive", "reward_ctrl", "reward_failure")
    assert all(isinstance(info[k], float) for k in parts)
    assert reward == pytest.approx(sum(info[k] for k in parts))
    env.close()

    # the other forms of a design, and a design of another task
    whole = json.loads(path.read_text())
    assert RobotDesignEnv("locomotion2d", design=whole).robot == robot
    assert RobotDesignEnv("locomotion2d", design=whole["design"]).robot == robot
    assert RobotDesignEnv("swimmer").robot == rb.seed_robot("swimmer")
    with pytest.raises(DesignError, match="pass task='locomotion2d'"):
        RobotDesignEnv("swimmer", design=path)
    with pytest.raises(FileNotFoundError):
        RobotDesignEnv("locomotion2d", design=tmp_path / "missing.json")


def test_same_seed_same_trajectory():
    robot = grown("locomotion3d", seed=2)

    def rollout(seed: int, steps: int = 40):
        env = RobotDesignEnv("locomotion3d", design=robot, max_episode_steps=steps)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(steps):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            assert obs in env.observation_space
            out.append(np.append(obs, reward))
            if terminated or truncated:
                break
        with pytest.raises(RuntimeError, match="reset"):
            env.step(env.action_space.sample())
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_render_gives_an_image_or_a_clear_error():
    env = gymnasium.make("edison/Swimmer-v0", render_mode="rgb_array", render_width=40, render_height=30)
    env.reset(seed=0)
    try:
        img = env.render()
    except RuntimeError as err:
        assert "MUJOCO_GL=egl" in str(err)
    else:
        assert img.shape == (30, 40, 3) and img.dtype == np.uint8
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        RobotDesignEnv("swimmer", render_mode="human")
