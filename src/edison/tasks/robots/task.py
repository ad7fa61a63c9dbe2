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
offscreen renderer (EGL or OSMesa on a machine without a display), from a free camera that frames
the robot and its ground (:func:`~edison.tasks.robots.env.frame_view`: from the side and slightly
above for the planar tasks with gravity, a whole gap in view over the Gap Crosser terrain), and
falls back to a line drawing of the capsules projected on the task's plane (top view for 3D) where
rendering is unavailable. Both are in :mod:`edison.tasks.robots.render`.
"""

from __future__ import annotations

from typing import Any, Hashable, Sequence

import numpy as np

from edison.core.checks import check_finite, check_int
from edison.core.task import DesignError, DesignTask
from edison.tasks.robots import body as rb
from edison.tasks.robots.env import (
    DESIGN_FEATURES,
    DEPTH_FEATURES,
    N_ATTRS,
    RobotEnv,
    graph_observation,
    reward_weights,
    sim_width,
)
from edison.tasks.robots.render import RENDER_HEIGHT, RENDER_WIDTH, design_picture, draw_robot  # noqa: F401
from edison.tasks.robots.specs import RobotSpec, get_spec

__all__ = [
    "GapCrosserTask",
    "Locomotion2DTask",
    "Locomotion3DTask",
    "RobotTask",
    "SwimmerTask",
    "draw_robot",
]

RENDER_MODES = ("auto", "mujoco", "lines")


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
        self.skeleton_steps = check_int("skeleton_steps", skeleton_steps, 0)
        self.attribute_steps = check_int(
            "attribute_steps", s.attribute_steps if attribute_steps is None else attribute_steps, 0
        )
        self.design_steps = self.skeleton_steps + self.attribute_steps
        self.max_episode_steps = check_int("max_episode_steps", max_episode_steps, 1)
        self.failure_penalty = check_finite("failure_penalty", failure_penalty)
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
        return design_picture(design, self.spec, self.render)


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
