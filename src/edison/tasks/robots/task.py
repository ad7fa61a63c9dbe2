"""The robot design tasks: design a robot's body tree and attributes, then make it move forward.

A trajectory has ``skeleton_steps`` skeleton-transform steps (one categorical action per body:
no-op, add a child, remove), then ``attribute_steps`` attribute-transform steps (five continuous
values per body), then the control episode in :class:`~edison.tasks.robots.env.RobotEnv`. Design
steps earn no reward. The design moves and rules are those of :mod:`edison.tasks.robots.body`.

Design observations (``N = structural_max_bodies(spec)``, padding rows zero)
------------------------------------------------------------------------
``nodes`` float32 ``[B, N, 9]`` (depth one-hot + the 5 stored design values), ``node_mask`` bool
``[B, N]``, ``parent`` int64 ``[B, N]`` (-1 for the root and padding), ``slot`` int64 ``[B, N]``
(:func:`~edison.tasks.robots.body.body_slots`), ``stage`` float32 ``[B, 3]`` (one-hot skeleton,
attribute, control), and ``action_mask`` bool ``[B, N, 3]`` (skeleton steps: every choice on every
body, or with ``mask_skeleton`` only the allowed ones; padding allows only the no-op) or ``attr_mask`` bool ``[B, N, 5]`` (attribute steps; False on padding).

Design actions: skeleton int64 ``[B, N]``, attribute float ``[B, N, 5]``; entries of padding
nodes (and of inert attributes) are ignored, and a skeleton move a body may not make is a no-op
(whether or not the observation masks it). The control stage is described in
:mod:`edison.tasks.robots.env`.

Pictures: :meth:`RobotTask.render_design` renders the design at its start pose with MuJoCo's
offscreen renderer (``MUJOCO_GL=egl`` or ``osmesa`` on a machine without a display), from a free
camera that frames the robot and its ground (:func:`~edison.tasks.robots.env.frame_view`: from the
side and slightly above for the planar tasks with gravity, a whole gap in view over the Gap
Crosser terrain), and falls back to a line drawing of the capsules projected on the task's plane
(top view for 3D) where rendering is unavailable.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Hashable, Sequence

import mujoco
import numpy as np

from edison.core.task import DesignError, DesignTask
from edison.tasks.robots import body as rb
from edison.tasks.robots.env import (
    DESIGN_FEATURES,
    DEPTH_FEATURES,
    N_ATTRS,
    RobotEnv,
    finite_number,
    frame_view,
    graph_observation,
    integer_at_least,
    raise_until_free,
    reward_weights,
    robot_model_xml,
    sim_width,
)
from edison.tasks.robots.specs import RobotSpec, get_spec

__all__ = [
    "GapCrosserTask",
    "Locomotion2DTask",
    "Locomotion3DTask",
    "RobotTask",
    "SwimmerTask",
    "draw_robot",
]

RENDER_HEIGHT, RENDER_WIDTH = 240, 320
RENDER_MODES = ("auto", "mujoco", "lines")
_gl_state = {"broken": ""}  # set once MuJoCo rendering failed in this process


class RobotTask(DesignTask):
    """One robot design task (``spec``: ``"swimmer"``, ``"locomotion2d"``, ``"locomotion3d"`` or
    ``"gapcrosser"``).

    Arguments: ``skeleton_steps`` and ``attribute_steps`` (``None``: the spec's, 5 each),
    ``max_episode_steps`` (the control time limit), ``failure_penalty`` (the reward of the step
    on which a design fails to build or its simulation goes unstable; that step ends the
    episode), ``render`` (``"auto"``: MuJoCo's renderer, else the line drawing; ``"mujoco"``:
    MuJoCo only, errors propagate; ``"lines"``: the line drawing only), ``mask_skeleton``
    (``False``, the reference's rule: the skeleton policy's categorical is not masked, it may
    choose a move a body may not make, and that move is a no-op; ``True``: forbidden moves are
    masked out of the categorical, so they are never drawn).

    The weights of the control reward's terms (:mod:`edison.tasks.robots.env`: the reward is
    ``forward + alive + ctrl + failure``): ``forward_weight`` (1: the reward is the root's forward
    velocity), ``alive_bonus`` (paid on every step that did not fail; ``None``: the spec's, 1 for
    2D Locomotion, 0.1 for Gap Crosser, 0 otherwise) and ``ctrl_cost`` (the ``ctrl`` term is
    ``-ctrl_cost * mean(ctrl ** 2)``; ``None``: the spec's, 1e-4 for Swimmer and 3D Locomotion,
    0 otherwise).
    """

    def __init__(
        self,
        spec: RobotSpec | str = "locomotion2d",
        skeleton_steps: int = 5,
        attribute_steps: int | None = None,
        max_episode_steps: int = 1000,
        failure_penalty: float = 0.0,
        render: str = "auto",
        mask_skeleton: bool = False,
        forward_weight: float = 1.0,
        alive_bonus: float | None = None,
        ctrl_cost: float | None = None,
    ):
        self.spec = s = get_spec(spec)
        self.name = s.name
        self.skeleton_steps = integer_at_least("skeleton_steps", skeleton_steps, 0)
        self.attribute_steps = integer_at_least(
            "attribute_steps", s.attribute_steps if attribute_steps is None else attribute_steps, 0
        )
        self.design_steps = self.skeleton_steps + self.attribute_steps
        self.max_episode_steps = integer_at_least("max_episode_steps", max_episode_steps, 1)
        self.failure_penalty = finite_number("failure_penalty", failure_penalty)
        self.forward_weight, self.alive_bonus, self.ctrl_cost = reward_weights(
            s, forward_weight, alive_bonus, ctrl_cost
        )
        if render not in RENDER_MODES:
            raise ValueError(f"render must be one of {', '.join(RENDER_MODES)}; got {render!r}")
        self.render = render
        if not isinstance(mask_skeleton, (bool, np.bool_)):
            raise ValueError(f"mask_skeleton must be true or false; got {mask_skeleton!r}")
        self.mask_skeleton = bool(mask_skeleton)
        self.max_nodes = rb.structural_max_bodies(s)
        self.sim_width = sim_width(s)
        self.node_dims = {
            "skeleton": DESIGN_FEATURES,
            "attribute": DESIGN_FEATURES,
            "control": DEPTH_FEATURES + self.sim_width + N_ATTRS,
        }
        self._null = rb.seed_robot(s)
        self.train_defaults = {
            "steps": 50_000_000,  # the paper's budget: 1000 iterations of 50 000 steps
            "gamma": s.gamma,
            "lam": 0.95,
            "batch_size": 50_000,
            "minibatch": 2048,
            "epochs": 10,
            "lr": 5e-5,
            "critic_lr": 3e-4,
            "clip": 0.2,
            "max_grad_norm": 40.0,  # the policy's; the value network's gradient is not clipped
            "clip_critic_grad": False,
            "vf_coef": 2.0,  # 2 x the 0.5 x MSE of ppo_loss: the reference's plain MSE value loss
            "adam_eps": 1e-8,  # torch's default, the reference's
            "minibatch_by_stage": True,  # the reference's batch_design: design samples together
            "drop_partial_minibatch": True,
            "ent_coef": 0.0,
            "hidden": [128, 128],  # the actors' joint-specialised MLP (see make_policy)
            "num_envs": 32,
            "restart_min": 8,  # start trajectories 8 at a time: batched design-stage calls
            "eval_episodes": 4,
            # Re-evaluation rounds cost whole episodes (up to 1000 steps): fewer designs, and two
            # episodes each (deterministic control from nearly the same start varies little).
            "reeval_top": 20,
            "reeval_episodes": 2,
            # this machine's cores (config.resolve_auto): sampling and the update take turns
            "workers": "auto",
            "torch_threads": "auto",
        }

    # -- designs -------------------------------------------------------------------------------
    def null_design(self) -> rb.Robot:
        return self._null

    def design_key(self, design: rb.Robot) -> Hashable:
        return rb.canonical_key(design)

    def design_stage(self, step: int) -> str:
        return "skeleton" if step < self.skeleton_steps else "attribute"

    def _check(self, designs: Sequence[Any], step: int) -> list[rb.Robot]:
        if not 0 <= step < self.design_steps:
            raise ValueError(f"design step {step} out of range 0..{self.design_steps - 1}")
        out = []
        for i, d in enumerate(designs):
            if not isinstance(d, rb.Robot) or d.spec_name != self.name:
                what = d.spec_name if isinstance(d, rb.Robot) else type(d).__name__
                raise DesignError(f"design {i} is not a {self.name} robot ({what})")
            out.append(d)
        return out

    def design_observe(self, designs: Sequence[rb.Robot], step: int) -> dict[str, np.ndarray]:
        robots = self._check(designs, step)
        return graph_observation(robots, self.max_nodes, self.design_stage(step), self.mask_skeleton)

    def design_apply(self, designs: Sequence[rb.Robot], step: int, actions: Any) -> list[rb.Robot]:
        robots = self._check(designs, step)
        a = np.asarray(actions)
        b, N = len(robots), self.max_nodes
        if self.design_stage(step) == "skeleton":
            if a.shape != (b, N):
                raise ValueError(f"skeleton actions must have shape ({b}, {N}); got {a.shape}")
            if a.size and not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"skeleton actions must be integers; got dtype {a.dtype}")
            return [rb.apply_skeleton(r, a[i, : r.n_bodies], forbidden="noop") for i, r in enumerate(robots)]
        if a.shape != (b, N, N_ATTRS):
            raise ValueError(f"attribute actions must have shape ({b}, {N}, {N_ATTRS}); got {a.shape}")
        out = []
        for i, r in enumerate(robots):
            ai = np.asarray(a[i, : r.n_bodies], dtype=np.float64)
            out.append(rb.apply_attributes(r, np.where(rb.attribute_mask(r), ai, 0.0)))
        return out

    # -- control ---------------------------------------------------------------------------------
    def make_control_env(self, num_envs: int, suite: str = "train") -> RobotEnv:
        if suite not in ("train", *self.eval_suites()):
            raise ValueError(f"unknown suite {suite!r} for {self.name}; choose 'train' or one of {self.eval_suites()}")
        return RobotEnv(self.spec, num_envs, self.max_episode_steps, self.failure_penalty,
                        forward_weight=self.forward_weight, alive_bonus=self.alive_bonus, ctrl_cost=self.ctrl_cost)

    def eval_suites(self) -> list[str]:
        return ["eval"]

    # -- policies ----------------------------------------------------------------------------------
    def make_policy(self, hidden: Sequence[int], seed: int):
        """The graph policy (:class:`~edison.models.gnn.GraphPolicy`). ``hidden`` (the ``hidden``
        setting, ``[128, 128]`` for the robot tasks) are the hidden widths of the three actors'
        joint-specialised MLPs; the other sizes are the reference's and fixed: the input
        ``Linear`` and three ``GraphConv`` layers of 64 (actors and critic), the critic's
        ``[512, 256]`` MLP."""
        from edison.models.gnn import GraphPolicy

        widths = list(hidden)
        if not widths or any(isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in widths):
            raise ValueError(f"hidden (the joint-specialised MLP widths of the {self.name} actors) must be a "
                             f"non-empty list of positive integers; got {hidden!r}")
        return GraphPolicy(node_dims=dict(self.node_dims), max_nodes=self.max_nodes, seed=seed,
                           hidden=[int(h) for h in widths], leading_features=DEPTH_FEATURES)

    # -- files and pictures --------------------------------------------------------------------------
    def design_to_json(self, design: rb.Robot) -> dict:
        if not isinstance(design, rb.Robot):
            raise DesignError(f"not a robot design: {type(design).__name__}")
        return rb.to_json(design)

    def design_from_json(self, data: Any) -> rb.Robot:
        return rb.from_json(data, spec=self.spec)

    def describe_design(self, design: rb.Robot) -> str:
        depth = max(b.depth for b in design.bodies)
        return f"{design.n_bodies} bodies, depth {depth}"

    def render_design(self, design: rb.Robot) -> np.ndarray:
        if not isinstance(design, rb.Robot) or design.spec_name != self.name:
            raise DesignError(f"not a {self.name} robot: {type(design).__name__}")
        if self.render == "lines":
            return draw_robot(design)
        if self.render == "mujoco":
            return self._render_mujoco(design)
        if not _gl_state["broken"]:
            try:
                return self._render_mujoco(design)
            except Exception as err:  # no GL context here: draw instead, and stop trying
                _gl_state["broken"] = f"{type(err).__name__}: {err}"
        return draw_robot(design)

    def _render_mujoco(self, design: rb.Robot) -> np.ndarray:
        model = mujoco.MjModel.from_xml_string(robot_model_xml(design, self.spec))
        data = mujoco.MjData(model)
        if self.spec.reset_raise_until_free:
            raise_until_free(model, data, 1, self.spec.reset_raise_step)
        else:
            mujoco.mj_forward(model, data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            renderer = mujoco.Renderer(model, RENDER_HEIGHT, RENDER_WIDTH)
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        lookat, camera.distance, camera.azimuth, camera.elevation = frame_view(
            model, data, self.spec, RENDER_WIDTH / RENDER_HEIGHT
        )
        camera.lookat[:] = lookat
        try:
            renderer.update_scene(data, camera=camera)
            img = np.asarray(renderer.render(), dtype=np.uint8)
        finally:
            renderer.close()
        return np.ascontiguousarray(img[:, :, :3])


class SwimmerTask(RobotTask):
    def __init__(self, **kwargs: Any):
        super().__init__("swimmer", **kwargs)


class Locomotion2DTask(RobotTask):
    def __init__(self, **kwargs: Any):
        super().__init__("locomotion2d", **kwargs)


class Locomotion3DTask(RobotTask):
    def __init__(self, **kwargs: Any):
        super().__init__("locomotion3d", **kwargs)


class GapCrosserTask(RobotTask):
    def __init__(self, **kwargs: Any):
        super().__init__("gapcrosser", **kwargs)


# -- the line drawing ---------------------------------------------------------------------------------
_BACKGROUND = np.array([246, 246, 242], dtype=np.uint8)
_GROUND = np.array([120, 150, 120], dtype=np.uint8)
_JOINT = np.array([40, 40, 40], dtype=np.uint8)
_DEPTH_COLOURS = np.array([[70, 90, 160], [214, 96, 77], [230, 160, 60], [90, 160, 100]], dtype=np.uint8)


def _capsules(robot: rb.Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """World start/end points (at ``qpos0``), radii and depths of every body's geom."""
    spec = robot.spec
    vals = rb.attribute_values(robot)
    bones = rb.bone_vectors(robot)
    starts = rb.body_starts(robot)
    p0 = np.zeros_like(starts)
    p1 = np.zeros_like(starts)
    radius = np.zeros(robot.n_bodies)
    for i in range(robot.n_bodies):
        if i == 0 and spec.root_sphere_radius is not None:
            p0[i] = p1[i] = starts[i]
            radius[i] = spec.root_sphere_radius
            continue
        length = float(np.linalg.norm(bones[i]))
        ext = vals[i, rb.EXT_START] if length >= rb.MIN_BONE_LENGTH else 0.0
        d = bones[i] / length if length >= rb.MIN_BONE_LENGTH else np.zeros(3)
        p0[i] = starts[i] - ext * d
        p1[i] = starts[i] + bones[i]
        radius[i] = vals[i, rb.RADIUS]
    depth = np.array([b.depth for b in robot.bodies])
    return p0, p1, radius, depth


def draw_robot(robot: rb.Robot, height: int = RENDER_HEIGHT, width: int = RENDER_WIDTH) -> np.ndarray:
    """``uint8 [height, width, 3]``: the capsules projected on the task's plane (x-z for the
    planar tasks with gravity, x-y for Swimmer and, seen from above, for 3D), coloured by depth,
    joints dark, with the ground where it is in view (over the Gap Crosser terrain its profile,
    at least a period and a gap long, so a gap shows)."""
    spec = robot.spec
    p0, p1, radius, depth = _capsules(robot)
    joints = rb.body_starts(robot)
    ground = 0.0
    if spec.plane == "xz":
        ground = spec.terrain.top if spec.terrain is not None else 0.0
    if spec.plane == "xz" and spec.reset_raise_until_free:  # raised off the ground as at a reset
        low = float(np.minimum(p0[:, 2], p1[:, 2]).min() - radius.max(initial=0.0))
        step = spec.reset_raise_step
        lift = step * math.ceil((ground - low) / step - 1e-9) if low < ground else 0.0
        for p in (p0, p1, joints):
            p[:, 2] += lift
    axes = (0, 2) if spec.plane == "xz" else (0, 1)
    a0, a1 = p0[:, axes], p1[:, axes]
    pts = np.concatenate([a0, a1])
    r = np.concatenate([radius, radius])
    lo = (pts - r[:, None]).min(axis=0)
    hi = (pts + r[:, None]).max(axis=0)
    if spec.plane == "xz":
        lo[1] = min(lo[1], ground - (0.6 if spec.terrain is not None else 0.05))  # a strip of ground
    if spec.terrain is not None:
        mid, half = (lo[0] + hi[0]) / 2, (spec.terrain.period + 1.3) / 2
        lo[0], hi[0] = min(lo[0], mid - half), max(hi[0], mid + half)
    span = np.maximum(hi - lo, 0.2)
    margin = 12
    scale = min((width - 2 * margin) / span[0], (height - 2 * margin) / span[1])
    centre = (lo + hi) / 2

    def to_px(p: np.ndarray) -> np.ndarray:  # (u, v) world -> (col, row) pixels
        col = width / 2 + (p[..., 0] - centre[0]) * scale
        row = height / 2 - (p[..., 1] - centre[1]) * scale
        return np.stack([col, row], axis=-1)

    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = _BACKGROUND
    if spec.plane == "xz":
        x = centre[0] + (np.arange(width) + 0.5 - width / 2) / scale
        z = spec.terrain.height(x) if spec.terrain is not None else np.full(width, ground)
        with np.errstate(invalid="ignore"):
            top = np.where(np.isfinite(z), np.round(height / 2 - (z - centre[1]) * scale), height)
        below = np.arange(height)[:, None] >= np.clip(top, 0, height)[None, :]
        img[below] = _GROUND
    rows, cols = np.mgrid[0:height, 0:width]
    pix = np.stack([cols + 0.5, rows + 0.5], axis=-1).astype(np.float64)

    def fill_segment(q0: np.ndarray, q1: np.ndarray, rad: float, colour: np.ndarray) -> None:
        c0, r0 = np.floor(np.minimum(q0, q1) - rad - 1).astype(int)
        c1, r1 = np.ceil(np.maximum(q0, q1) + rad + 1).astype(int)
        c0, r0 = max(c0, 0), max(r0, 0)
        c1, r1 = min(c1, width), min(r1, height)
        if c0 >= c1 or r0 >= r1:
            return
        p = pix[r0:r1, c0:c1]
        d = q1 - q0
        dd = float(d @ d)
        t = np.clip(((p - q0) @ d) / dd, 0.0, 1.0) if dd > 1e-12 else np.zeros(p.shape[:2])
        near = q0 + t[..., None] * d
        dist = np.linalg.norm(p - near, axis=-1)
        img[r0:r1, c0:c1][dist <= rad] = colour

    q0s, q1s = to_px(a0), to_px(a1)
    for i in np.argsort(depth, kind="stable"):
        colour = _DEPTH_COLOURS[min(int(depth[i]), len(_DEPTH_COLOURS) - 1)]
        fill_segment(q0s[i], q1s[i], max(radius[i] * scale, 1.5), colour)
    starts = to_px(joints[:, axes])
    for i in range(1, robot.n_bodies):
        fill_segment(starts[i], starts[i], 2.5, _JOINT)
    return img
