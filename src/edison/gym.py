"""Gymnasium environments that run one fixed robot design.

:class:`RobotDesignEnv` runs a single design of one of the robot tasks (a trained design, read
from a run's ``designs/best_{rank}.json``, or the task's seed design) in one slot of the task's
:class:`~edison.tasks.robots.env.RobotEnv`, so a design found by EDiSon can be handed to any
Gymnasium control learner and behaves exactly as in training (same model, rewards,
terminations, reset noise).

Spaces
------
* Observation: ``Box(float32, (n_bodies * F,))``, the control-stage node features of the
  design's bodies (body 0 the root, then the design's canonical order), row after row; ``F`` is
  ``RobotEnv.node_dim`` (depth one-hot 4, the task's simulation features, the 5 stored design
  values; see :mod:`edison.tasks.robots.env`). Bounds are finite where the feature is bounded
  (one-hots, design values, the clipped velocities, the quaternion, the Gap Crosser phase;
  ``[-1, 1]`` for entries that are always 0) and infinite for positions and angles.
* Action: ``Box(-1, 1, (n_bodies - 1,), float32)``, the torque command of each actuated body
  (bodies ``1..n-1`` in order; actuator ``k`` drives body ``k + 1``). Commands outside
  ``[-1, 1]`` are clipped, non-finite ones count as 0.

``step`` returns ``(obs, reward, terminated, truncated, info)``; ``info`` holds the named
reward terms (``reward_forward``, ``reward_alive``, ``reward_ctrl``, ``reward_failure``, which
sum to the reward) and ``design_failed``, ``unstable``, ``x_position``, all as floats. The
episode is truncated after ``max_episode_steps`` actions.

Rendering: ``render_mode="rgb_array"`` renders the model's tracking camera (``track``) with
``mujoco.Renderer``, offscreen through EGL or OSMesa where there is no display (or the backend
``MUJOCO_GL`` names; see :mod:`edison.tasks.robots.render`); where no backend works, ``render()``
raises ``RuntimeError`` saying so.

Registration: importing this module (or calling :func:`register_envs`) registers
``edison/Swimmer-v0``, ``edison/Locomotion2D-v0``, ``edison/Locomotion3D-v0`` and
``edison/GapCrosser-v0``, so ``gymnasium.make("edison.gym:edison/Locomotion2D-v0",
design="run/designs/best_1.json")`` works without an explicit import. They are registered with
``max_episode_steps=1000``; ``gymnasium.make(..., max_episode_steps=K)`` can shorten episodes,
not lengthen them past the environment's own limit (construct :class:`RobotDesignEnv` with
``max_episode_steps=K`` for that).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as _err:  # pragma: no cover - depends on the installation
    raise ImportError("edison.gym needs gymnasium: pip install 'gymnasium>=1.0'") from _err

from edison.core.checks import check_int
from edison.core.task import DesignError
from edison.tasks.robots import body as rb
from edison.tasks.robots.env import DEPTH_FEATURES, N_ATTRS
from edison.tasks.robots.kinematics import kinematics
from edison.tasks.robots.render import Camera, MujocoUnavailable
from edison.tasks.robots.specs import SPECS, RobotSpec

__all__ = ["ENV_IDS", "RobotDesignEnv", "load_design", "register_envs"]

#: Gymnasium id -> robot task name.
ENV_IDS: dict[str, str] = {
    "edison/Swimmer-v0": "swimmer",
    "edison/Locomotion2D-v0": "locomotion2d",
    "edison/Locomotion3D-v0": "locomotion3d",
    "edison/GapCrosser-v0": "gapcrosser",
}
_ENTRY_POINT = "edison.gym:RobotDesignEnv"
_MAX_SEED = 2**31 - 1
_NO_GL = (
    "MuJoCo offscreen rendering is unavailable in this process ({}); "
    "set MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (software) before starting Python"
)


def _make_robot_task(task: str, **task_args: Any):
    import edison.tasks  # noqa: F401  (registers the built-in tasks)
    from edison.core.task import make_task
    from edison.tasks.robots.task import RobotTask

    if not isinstance(task, str):
        raise ValueError(f"task must be the name of a robot task; got {type(task).__name__}")
    t = make_task(task, **task_args)
    if not isinstance(t, RobotTask):
        raise ValueError(f"task {task!r} is not a robot task; choose one of: {', '.join(sorted(ENV_IDS.values()))}")
    return t


def load_design(design: Any, task: Any) -> rb.Robot:
    """The :class:`~edison.tasks.robots.body.Robot` that ``design`` stands for, for ``task``.

    ``design``: a ``Robot``; a design JSON object (``{"spec", "bodies"}``) or a best-design file
    object (``{"design": {...}, ...}``); a path to a JSON file holding either; or ``None`` for
    the task's seed design. ``task`` is a robot task object. Raises
    :class:`~edison.core.task.DesignError` for a design of another task or a broken one, and
    ``FileNotFoundError`` for a missing file.
    """
    if design is None:
        return task.null_design()
    if isinstance(design, rb.Robot):
        if design.spec_name != task.name:
            raise DesignError(
                f"the design is for task {design.spec_name!r}, not {task.name!r}; pass task={design.spec_name!r}"
            )
        return design
    where = ""
    if isinstance(design, (str, os.PathLike)):
        path = Path(design)
        if not path.is_file():
            raise FileNotFoundError(f"design file {path} does not exist")
        from edison.core.jsonfile import read_json

        design = read_json(path, "design file", DesignError)
        where = f"design file {path}: "
    if isinstance(design, dict) and "design" in design and "bodies" not in design:
        design = design["design"]
    if not isinstance(design, dict):
        raise DesignError(
            f"{where}a design is a Robot, a design JSON object, a best-design file object or a path to one; "
            f"got {type(design).__name__}"
        )
    name = design.get("spec")
    if isinstance(name, str) and name in SPECS and name != task.name:
        raise DesignError(f"{where}the design is for task {name!r}, not {task.name!r}; pass task={name!r}")
    try:
        return task.design_from_json(design)
    except DesignError as err:
        raise DesignError(f"{where}{err}") from None


def _feature_bounds(spec: RobotSpec, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float32 ``[n, F]`` of the control features (layout of ``RobotEnv``): the
    one-hots in ``[0, 1]``, the design values in ``[-1, 1]``, the simulation features of the
    root (row 0) and of the other bodies as the task's kinematics bounds them
    (:meth:`~edison.tasks.robots.kinematics.Kinematics.sim_bounds`).

    Entries that are always 0 get ``[-1, 1]`` (a zero-width interval draws a warning from
    Gymnasium's checker on every ``make``).
    """
    sim_lo, sim_hi = kinematics(spec).sim_bounds(spec.obs_velocity_clip)
    rows = np.minimum(np.arange(n), 1)  # the root's row, then the other bodies'
    depth, design = np.ones((n, DEPTH_FEATURES), dtype=np.float32), np.ones((n, N_ATTRS), dtype=np.float32)
    lo = np.concatenate([np.zeros_like(depth), sim_lo[rows], -design], axis=1)
    hi = np.concatenate([depth, sim_hi[rows], design], axis=1)
    return lo, hi


class RobotDesignEnv(gymnasium.Env):
    """One fixed robot design of a robot task as a Gymnasium environment (see the module docstring).

    Arguments: ``task`` (a robot task name: ``"swimmer"``, ``"locomotion2d"``, ``"locomotion3d"``,
    ``"gapcrosser"``), ``design`` (see :func:`load_design`; ``None``: the task's seed design),
    ``max_episode_steps`` (the time limit in actions), ``render_mode`` (``None`` or
    ``"rgb_array"``), ``render_width`` / ``render_height`` (pixels), and any further keyword
    arguments of the task (e.g. ``failure_penalty``), as stored in a run's ``task_args``.
    A design MuJoCo cannot build or place raises :class:`~edison.core.task.DesignError`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 125}

    def __init__(
        self,
        task: str = "locomotion2d",
        design: Any = None,
        max_episode_steps: int = 1000,
        render_mode: str | None = None,
        render_width: int = 640,
        render_height: int = 480,
        **task_args: Any,
    ):
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}; got {render_mode!r}"
            )
        check_int("render_width", render_width, 1)
        check_int("render_height", render_height, 1)
        self.task = _make_robot_task(task, max_episode_steps=max_episode_steps, **task_args)
        self.robot_spec: RobotSpec = self.task.spec
        self.robot: rb.Robot = load_design(design, self.task)
        self.render_mode = render_mode
        self.render_width, self.render_height = int(render_width), int(render_height)
        self.max_episode_steps = self.task.max_episode_steps
        self.metadata = {**type(self).metadata, "render_fps": int(round(1.0 / self.robot_spec.control_dt))}

        self._env = self.task.make_control_env(1)
        self._env.reset([0], [self.robot], [0])
        err = self._env.slot_error(0)
        if err:
            raise DesignError(f"the {self.task.name} design cannot be simulated: {err}")
        first = self._env.observe([0])
        n = self.robot.n_bodies
        self.n_bodies = n
        self.node_dim = int(self._env.node_dim)
        self._act_idx = np.flatnonzero(first["act_mask"][0])
        self.n_actuated = int(self._act_idx.size)
        lo, hi = _feature_bounds(self.robot_spec, n)
        self.observation_space = spaces.Box(low=lo.reshape(-1), high=hi.reshape(-1), dtype=np.float32)
        self.action_space = spaces.Box(low=-1.0, high=1.0, shape=(self.n_actuated,), dtype=np.float32)
        self._actions = np.zeros((1, self._env.max_nodes), dtype=np.float64)
        self._running = False
        self._camera: Camera | None = None

    # -- simulation access ------------------------------------------------------------------------
    @property
    def model(self) -> mujoco.MjModel | None:
        """The simulated ``MjModel`` (``None`` where the last reset could not place the design)."""
        sd = self._env.slot_data(0)
        return None if sd is None else sd[0]

    @property
    def data(self) -> mujoco.MjData | None:
        """The simulated ``MjData`` (``None`` where the last reset could not place the design)."""
        sd = self._env.slot_data(0)
        return None if sd is None else sd[1]

    def _observe(self) -> np.ndarray:
        nodes = self._env.observe([0])["nodes"][0, : self.n_bodies]
        return np.ascontiguousarray(nodes, dtype=np.float32).reshape(-1)

    # -- gymnasium API ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``seed`` seeds ``np_random``, which draws the simulation's reset
        seed (the reset noise). ``options`` is accepted and unused (the design is fixed)."""
        super().reset(seed=seed)
        env_seed = int(self.np_random.integers(0, _MAX_SEED))
        self._env.reset([0], [self.robot], [env_seed])
        self._running = True
        data = self.data
        info = {"x_position": float(data.qpos[0]) if data is not None else 0.0}
        return self._observe(), info

    def step(self, action: Any):
        if not self._running:
            raise RuntimeError("the episode has ended (or never started); call reset() first")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.n_actuated,):
            a = a.reshape(-1) if a.size == self.n_actuated else a
        if a.shape != (self.n_actuated,):
            raise ValueError(f"action must have shape ({self.n_actuated},); got {np.shape(action)}")
        self._actions[0, self._act_idx] = a
        res = self._env.step([0], self._actions)
        terminated = bool(res.terminated[0])
        truncated = bool(res.truncated[0])
        if terminated or truncated:
            self._running = False
        info = {k: float(v[0]) for k, v in res.info.items()}
        return self._observe(), float(res.reward[0]), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() was called without a render_mode; create the environment with render_mode='rgb_array'"
            )
            return None
        model, data = self.model, self.data
        if model is None or data is None:
            raise RuntimeError(f"nothing to render: {self._env.slot_error(0)}")
        if self._camera is None:
            self._camera = Camera(self.render_width, self.render_height)
        try:
            return self._camera.render(model, data, "track")
        except MujocoUnavailable as err:  # once failed, every later call fails at once
            raise RuntimeError(_NO_GL.format(err)) from err

    def close(self) -> None:
        if self._camera is not None:
            try:
                self._camera.close()
            finally:
                self._camera = None


def register_envs() -> list[str]:
    """Register the robot environments with Gymnasium (again is a no-op); returns their ids."""
    for env_id, task in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point=_ENTRY_POINT,
            kwargs={"task": task},
            max_episode_steps=1000,
        )
    return list(ENV_IDS)


register_envs()
