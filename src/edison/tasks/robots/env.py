"""The vectorised MuJoCo control environment of the robot design tasks.

Every slot of a :class:`RobotEnv` holds one robot (:class:`~edison.tasks.robots.body.Robot`) in
its own ``mujoco.MjData``; compiled models are cached per design (least recently used first out),
so a design that comes back costs no compile. The cache is keyed by the exact design, not by
:func:`~edison.tasks.robots.body.canonical_key`: that key rounds the stored values and ignores the
order of siblings, and node ``i`` of the observation must be body ``i`` of the design being run.
Slots are stepped one after another in a tight loop; observations, rewards and episode ends are
computed for all stepped slots at once in numpy. Misuse (bad shapes, stepping a slot whose
episode ended) raises ``ValueError``; nothing a design or its simulation does raises.

Observations (batch first, ``N = structural_max_bodies(spec)``, padding rows are zero)
-------------------------------------------------------------------------------------
``nodes``      float32 ``[B, N, 4 + S + 5]``: depth one-hot (4), ``S`` simulation features, the
               5 stored design values (:func:`~edison.tasks.robots.body.attribute_obs`).
               ``S`` (:func:`sim_width`) and the features, velocities clipped to
               ``+/- spec.obs_velocity_clip``, as the task's
               :mod:`~edison.tasks.robots.kinematics` lays them out:

               * ``"xz"``: root ``[angle, height, angular velocity, vz, vx]``,
                 others ``[q, 0, qdot, 0, 0]``; Gap Crosser leads every body's features with
                 the phase ``x / 3.2 - trunc(x / 3.2)`` of the root's x (in ``(-1, 1)``: negative
                 behind the start), as the reference does (so every joint sees where the gaps
                 are without message passing), so ``S`` is 5 or 6;
               * ``"xy"``: root ``[angle, vx, vy, angular velocity]``, others ``[q, qdot, 0, 0]``;
               * ``"3d"``: root ``[z, quaternion (4), qvel (6), 0, 0]``, others ``[0 x 11, q, qdot]``.

               The root's x (and y) are never observed.
``node_mask``  bool ``[B, N]``: bodies ``0..n-1`` in the robot's canonical order (0 is the root).
``parent``     int64 ``[B, N]``: parent index, -1 for the root and on padding.
``slot``       int64 ``[B, N]``: :func:`~edison.tasks.robots.body.body_slots` (0 on padding).
``stage``      float32 ``[B, 3]``: one-hot (skeleton, attribute, control); here ``[0, 0, 1]``.
``act_mask``   bool ``[B, N]``: bodies with a motor (every non-root body).

Actions
-------
float ``[B, N]`` (or ``[B, N, 1]``): the torque command of each body's hinge, clipped to
``[-1, 1]`` (non-finite commands count as 0); entries of the root and of padding are ignored.
Actuator ``k`` of the model drives body ``k + 1``.

Rewards (named in ``info``; the ``reward_*`` terms sum to the reward exactly)
------------------------------------------------------------------------------
A step is simulated (the commands applied, ``frame_skip`` MuJoCo steps, failures detected),
then its reward terms are computed and added in this order (:func:`total_reward`), then the
episode-end test runs. The weights are arguments of the env (and of the task):

``reward_forward``  ``forward_weight * (x_after - x_before) / control_dt`` of the root's x
                    (``qpos[0]``; default ``forward_weight`` 1);
``reward_alive``    ``alive_bonus`` on every simulated step, the episode's last included
                    (default ``spec.alive_bonus``);
``reward_ctrl``     ``-ctrl_cost * mean(ctrl ** 2)`` over the motors (clipped commands; default
                    ``spec.ctrl_cost``);
``reward_failure``  ``failure_penalty`` on a step that failed (then the other terms are 0).

Episode end
-----------
``terminated`` when the spec's tests fail after the step (the kinematics' ``healthy``; planar:
``min_height < root height < max_height`` and ``|root hinge angle| < max_root_angle_deg``; 3D:
the height test and ``tilt < max_tilt_deg`` with tilt the angle between the root's z axis and
the world's; Swimmer: none), or when the step failed: the design did not build
(``info["design_failed"] = 1``, on the first step of the episode) or the simulation went
unstable (non-finite ``qpos``/``qvel``, any MuJoCo warning during the step, e.g. bad ``qacc``;
``info["unstable"] = 1``). A failed step never raises; its reward is ``failure_penalty``.
``truncated`` when ``max_episode_steps`` steps ran and the episode did not terminate on that
step.

Reset
-----
:func:`start_pose`: ``qpos = qpos0 + U(-r, r)``, ``qvel = U(-r, r)`` with ``r = spec.reset_noise``
from ``numpy.random.default_rng(seed)``; 3D: the root height is then set to ``spec.reset_root_z``
and the root quaternion renormalised. Where the spec sets ``reset_raise_until_free`` (Gap Crosser),
the robot is then raised in steps of ``spec.reset_raise_step`` until no robot geom touches a
ground geom (a geom of the world body; contacts within the margin count); robot geoms touching
each other do not stop the raise, and robots are only raised, never lowered. Every other task
starts its root where ``qpos0`` and the noise put it, whatever the design: 2D Locomotion's root at
z 1.25 (a design grown below the floor starts inside it and is pushed out by the contacts), as
Transform2Act's hopper does (``env_init_height`` is off).

Self-contacts
-------------
Where the spec turns self-collision on (the ``"xz"`` tasks), contacts between a body and its
parent are excluded (MuJoCo's parent filter) and so are contacts between siblings: siblings
start at the same point, their parent's bone end, so their capsules overlap there whatever the
joint angles, a contact no motion can resolve. All other pairs of robot geoms collide.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Sequence

import mujoco
import numpy as np

from edison.core.checks import as_slots, check_finite, check_int
from edison.core.task import ControlEnv, StepResult
from edison.tasks.robots import mjcf
from edison.tasks.robots.body import (
    STAGES,
    Robot,
    attribute_mask,
    body_slots,
    node_features_design,
    skeleton_mask,
    structural_max_bodies,
)
from edison.tasks.robots.kinematics import kinematics
from edison.tasks.robots.specs import RobotSpec, get_spec

_log = logging.getLogger("edison.robots")


def _route_mujoco_warnings() -> None:
    """Send MuJoCo's warnings to the ``edison.robots`` logger instead of stdout and
    ./MUJOCO_LOG.TXT; instability itself is detected from ``data.warning`` counters."""
    mujoco.set_mju_user_warning(lambda msg: _log.debug("mujoco: %s", msg))

__all__ = [
    "DESIGN_FEATURES",
    "STAGES",
    "DesignGraph",
    "RobotEnv",
    "design_graph",
    "frame_view",
    "graph_observation",
    "raise_until_free",
    "reward_weights",
    "robot_model_xml",
    "sim_width",
    "start_pose",
    "total_reward",
]

DEPTH_FEATURES = 4
DESIGN_FEATURES = 9  # depth one-hot (4) + the 5 stored design values
N_ATTRS = 5
_MAX_RAISES = 400  # 20 m at 0.05 m per raise: far beyond any valid robot's reach


def sim_width(spec: RobotSpec | str) -> int:
    """``S``: the number of simulation features per node of the task's control observations."""
    return kinematics(spec).sim_width


def reward_weights(spec: RobotSpec, forward_weight: Any = 1.0, alive_bonus: Any = None,
                   ctrl_cost: Any = None) -> tuple[float, float, float]:
    """``(forward_weight, alive_bonus, ctrl_cost)`` checked finite, ``None`` standing for the
    spec's ``alive_bonus`` / ``ctrl_cost``."""
    return (
        check_finite("forward_weight", forward_weight),
        check_finite("alive_bonus", spec.alive_bonus if alive_bonus is None else alive_bonus),
        check_finite("ctrl_cost", spec.ctrl_cost if ctrl_cost is None else ctrl_cost),
    )


def total_reward(terms: dict[str, np.ndarray]) -> np.ndarray:
    """The reward terms added in their order: ``((t0 + t1) + t2) + ...``, so the reward is the
    same float, bit for bit, as any sum of the same terms in the same order."""
    values = list(terms.values())
    total = values[0].copy()
    for term in values[1:]:
        total += term
    return total


# -- design-side graph arrays -----------------------------------------------------------------------
@dataclass(frozen=True)
class DesignGraph:
    """Padded per-node arrays of one robot (``N`` rows)."""

    n: int
    features: np.ndarray  # float32 [N, 9]
    mask: np.ndarray  # bool [N]
    parent: np.ndarray  # int64 [N]
    slot: np.ndarray  # int64 [N]


def design_graph(robot: Robot, max_nodes: int) -> DesignGraph:
    """The robot's node features, mask, parents and slots padded to ``max_nodes`` rows."""
    n = robot.n_bodies
    if n > max_nodes:
        raise ValueError(f"robot has {n} bodies, more than the {max_nodes} nodes of the observation")
    feats = np.zeros((max_nodes, DESIGN_FEATURES), dtype=np.float32)
    feats[:n] = node_features_design(robot)
    mask = np.zeros(max_nodes, dtype=bool)
    mask[:n] = True
    parent = np.full(max_nodes, -1, dtype=np.int64)
    parent[:n] = [b.parent for b in robot.bodies]
    slot = np.zeros(max_nodes, dtype=np.int64)
    slot[:n] = body_slots(robot)
    return DesignGraph(n, feats, mask, parent, slot)


def graph_observation(robots: Sequence[Robot], max_nodes: int, stage: str,
                      mask_skeleton: bool = False) -> dict[str, np.ndarray]:
    """Design-stage observations (``stage`` ``"skeleton"`` or ``"attribute"``) of a batch.

    ``action_mask`` (skeleton steps) allows every choice on every body unless ``mask_skeleton``,
    then only the allowed ones (:func:`~edison.tasks.robots.body.skeleton_mask`); padding allows
    only the no-op either way."""
    if stage not in ("skeleton", "attribute"):
        raise ValueError(f"design stage must be 'skeleton' or 'attribute', got {stage!r}")
    b = len(robots)
    nodes = np.zeros((b, max_nodes, DESIGN_FEATURES), dtype=np.float32)
    mask = np.zeros((b, max_nodes), dtype=bool)
    parent = np.full((b, max_nodes), -1, dtype=np.int64)
    slot = np.zeros((b, max_nodes), dtype=np.int64)
    stage_oh = np.zeros((b, len(STAGES)), dtype=np.float32)
    stage_oh[:, STAGES.index(stage)] = 1.0
    obs = {"nodes": nodes, "node_mask": mask, "parent": parent, "slot": slot, "stage": stage_oh}
    if stage == "skeleton":
        am = np.zeros((b, max_nodes, 3), dtype=bool)
        am[:, :, 0] = True  # padding: only the no-op
        obs["action_mask"] = am
    else:
        obs["attr_mask"] = np.zeros((b, max_nodes, N_ATTRS), dtype=bool)
    for i, r in enumerate(robots):
        g = design_graph(r, max_nodes)
        n = g.n
        nodes[i] = g.features
        mask[i] = g.mask
        parent[i] = g.parent
        slot[i] = g.slot
        if stage == "skeleton":
            obs["action_mask"][i, :n] = skeleton_mask(r) if mask_skeleton else True
        else:
            obs["attr_mask"][i, :n] = attribute_mask(r)
    return obs


# -- models -------------------------------------------------------------------------------------------
def robot_model_xml(robot: Robot, spec: RobotSpec) -> str:
    """The MJCF text the env simulates: :func:`~edison.tasks.robots.mjcf.compile_mjcf` plus the
    sibling contact exclusions (see the module docstring)."""
    xml = mjcf.compile_mjcf(robot, spec)
    if not (spec.contacts and spec.self_collision):
        return xml
    pairs = []
    for kids in robot.children:
        for a in range(len(kids)):
            for b in range(a + 1, len(kids)):
                pairs.append(f'<exclude body1="b{kids[a]}" body2="b{kids[b]}"/>')
    if not pairs:
        return xml
    end = xml.rindex("</mujoco>")
    return xml[:end] + "<contact>\n" + "\n".join(pairs) + "\n</contact>\n" + xml[end:]


def raise_until_free(model: mujoco.MjModel, data: mujoco.MjData, z_index: int, step: float) -> int:
    """Raise ``qpos[z_index]`` by ``step`` until no robot geom touches a ground geom (a geom of
    the world body); returns the number of raises. ``data`` is left after ``mj_forward``."""
    ground = model.geom_bodyid == 0
    mujoco.mj_forward(model, data)
    k = 0
    while data.ncon and ground[data.contact.geom].any():
        if k >= _MAX_RAISES:
            raise RuntimeError(f"robot still touches the ground after {k} raises")
        data.qpos[z_index] += step
        mujoco.mj_forward(model, data)
        k += 1
    return k


def start_pose(model: mujoco.MjModel, data: mujoco.MjData, spec: RobotSpec,
               rng: np.random.Generator | None = None) -> None:
    """Put ``data`` in the pose an episode starts from, after ``mj_forward``: ``qpos0`` and zero
    velocities, plus the reset noise ``U(-r, r)`` on both (``r = spec.reset_noise``, drawn from
    ``rng``: qpos first; none without ``rng``); the root placed by the task's kinematics (3D: at
    ``spec.reset_root_z``, quaternion renormalised); then, where ``spec.reset_raise_until_free``,
    raised until it no longer touches the ground (:func:`raise_until_free`)."""
    mujoco.mj_resetData(model, data)
    kin = kinematics(spec)
    if rng is None:
        qpos, qvel = model.qpos0.copy(), np.zeros(model.nv)
    else:
        r = spec.reset_noise
        qpos = model.qpos0 + rng.uniform(-r, r, size=model.nq)
        qvel = rng.uniform(-r, r, size=model.nv)
    kin.place_root(qpos)
    data.qpos[:] = qpos
    data.qvel[:] = qvel
    if spec.reset_raise_until_free:
        raise_until_free(model, data, kin.height_index, spec.reset_raise_step)
    else:
        mujoco.mj_forward(model, data)


# -- pictures ---------------------------------------------------------------------------------------
_VIEW_MARGIN = 1.12  # the framed box's half extents times this: a margin around the robot


def frame_view(
    model: mujoco.MjModel, data: mujoco.MjData, spec: RobotSpec, aspect: float, reach: bool = False
) -> tuple[np.ndarray, float, float, float]:
    """``(lookat, distance, azimuth, elevation)`` of a free camera that frames the robot and its
    ground in a picture of width / height ``aspect``.

    The framed box holds every robot geom's bounding sphere (``reach``: the cube around the root
    that holds the robot in any pose, half side the farthest geom's reach from the root; for
    animations, where limbs swing out) and a strip of the ground under the robot (the floor or the
    top of the terrain, 0.1 m of it); over the Gap Crosser terrain it is at least one gap period
    plus the widest gap long, so a whole gap is in every picture. The distance puts every corner
    of the box inside the frame, with a margin. The angles are the kinematics' ``view_angles``:
    from -y, slightly down for the planar tasks with gravity, from above for Swimmer, from higher
    up for 3D."""
    kin = kinematics(spec)
    robot = model.geom_bodyid != 0
    centre, radius = data.geom_xpos[robot], model.geom_rbound[robot]
    lo = (centre - radius[:, None]).min(axis=0)
    hi = (centre + radius[:, None]).max(axis=0)
    if reach:
        root = data.xpos[1]
        r = float((np.linalg.norm(centre - root, axis=1) + radius).max())
        lo, hi = root - r, root + r
        if kin.grounded:  # nothing goes below the ground
            lo[2] = max(lo[2], spec.ground_height - 0.1)
    azimuth, elevation = kin.view_angles
    if kin.grounded:
        lo[2] = min(lo[2], spec.ground_height - 0.1)
    if spec.terrain is not None:
        span = spec.terrain.period + 1.3
        mid = (lo[0] + hi[0]) / 2
        lo[0], hi[0] = min(lo[0], mid - span / 2), max(hi[0], mid + span / 2)
    lookat = (lo + hi) / 2
    az, el = math.radians(azimuth), math.radians(elevation)
    forward = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([math.sin(az), -math.cos(az), 0.0])
    up = np.cross(right, forward)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    p = (corners - lookat) * _VIEW_MARGIN
    ty = math.tan(math.radians(float(model.vis.global_.fovy)) / 2)
    tx = ty * float(aspect)
    distance = max(
        float((np.abs(p @ right) / tx - p @ forward).max()),
        float((np.abs(p @ up) / ty - p @ forward).max()),
        0.5,
    )
    return lookat, distance, azimuth, elevation


def _set_camera(camera: mujoco.MjvCamera, lookat: np.ndarray, distance: float, azimuth: float, elevation: float) -> None:
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = lookat
    camera.distance = distance
    camera.azimuth = azimuth
    camera.elevation = elevation


@dataclass
class _Compiled:
    """What a slot needs of one design (shared by every slot that runs it)."""

    robot: Robot
    model: mujoco.MjModel | None  # None: the design failed to build
    error: str
    n: int
    nu: int
    nq: int
    nv: int
    nodes: np.ndarray  # float32 [N, F]: depth one-hot and design values; simulation columns 0
    mask: np.ndarray
    parent: np.ndarray
    slot: np.ndarray
    act: np.ndarray  # bool [N]
    gather: np.ndarray  # int64 [N, S]: column of the slot's state row per simulation feature


class RobotEnv(ControlEnv):
    """``num_envs`` independent MuJoCo simulations of robots of one task (see the module docstring).

    Arguments: ``spec`` (a :class:`RobotSpec` or its name), ``num_envs``, ``max_episode_steps``
    (the time limit), ``failure_penalty`` (the reward of a failed step), ``cache_size`` (compiled
    designs kept), and the weights of the reward terms (see the module docstring):
    ``forward_weight`` (1), ``alive_bonus`` and ``ctrl_cost`` (``None``: the spec's).
    """

    def __init__(
        self,
        spec: RobotSpec | str,
        num_envs: int,
        max_episode_steps: int = 1000,
        failure_penalty: float = 0.0,
        cache_size: int = 256,
        *,
        forward_weight: float = 1.0,
        alive_bonus: float | None = None,
        ctrl_cost: float | None = None,
    ):
        check_int("num_envs", num_envs, 1)
        check_int("max_episode_steps", max_episode_steps, 1)
        failure_penalty = check_finite("failure_penalty", failure_penalty)
        check_int("cache_size", cache_size, 0)
        _route_mujoco_warnings()
        self.spec = s = get_spec(spec)
        self.kinematics = kin = kinematics(s)
        self.num_envs = ne = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.failure_penalty = failure_penalty
        self.forward_weight, self.alive_bonus, self.ctrl_cost = reward_weights(
            s, forward_weight, alive_bonus, ctrl_cost
        )
        self.cache_size = int(cache_size)
        self.max_nodes = N = structural_max_bodies(s)
        self.sim_width = S = kin.sim_width
        self.node_dim = DEPTH_FEATURES + S + N_ATTRS
        self.frame_skip = int(s.frame_skip)
        self.control_dt = float(s.control_dt)
        self._nq_max = kin.root_nq + N - 1
        self._nv_max = kin.root_nv + N - 1
        self._q0 = 1  # state row: [0, qpos (padded), clipped qvel (padded)]
        self._v0 = 1 + self._nq_max
        self._state = np.zeros((ne, 1 + self._nq_max + self._nv_max), dtype=np.float64)
        self._nodes = np.zeros((ne, N, self.node_dim), dtype=np.float32)
        self._mask = np.zeros((ne, N), dtype=bool)
        self._parent = np.full((ne, N), -1, dtype=np.int64)
        self._slotid = np.zeros((ne, N), dtype=np.int64)
        self._act = np.zeros((ne, N), dtype=bool)
        self._gather = np.zeros((ne, N, S), dtype=np.int64)
        self._n_act = np.ones(ne, dtype=np.float64)
        self._steps = np.zeros(ne, dtype=np.int64)
        self._running = np.zeros(ne, dtype=bool)
        self._failed = np.zeros(ne, dtype=bool)
        self._errors: list[str] = [""] * ne
        # per slot: (model, data, ctrl view, qpos view, qvel view, state q view, state v view,
        # warning counters view, n bodies) or None
        self._sim: list[tuple | None] = [None] * ne
        self._views: list[tuple | None] = [None] * ne  # per slot: the camera framing (frame_camera)
        self._cache: OrderedDict[Any, _Compiled] = OrderedDict()

    # -- compiled designs ------------------------------------------------------------------------
    def _compile(self, design: Any) -> _Compiled:
        key = design if isinstance(design, Robot) else None
        if key is not None:
            try:
                hit = self._cache.get(key)
            except TypeError:
                hit = None
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        entry = self._build(design)
        if key is not None and self.cache_size > 0:
            self._cache[key] = entry
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return entry

    def _build(self, design: Any) -> _Compiled:
        s, N, S = self.spec, self.max_nodes, self.sim_width
        nodes = np.zeros((N, self.node_dim), dtype=np.float32)
        gather = np.zeros((N, S), dtype=np.int64)
        act = np.zeros(N, dtype=bool)
        if not isinstance(design, Robot) or design.spec_name != s.name:
            what = design.spec_name if isinstance(design, Robot) else type(design).__name__
            mask = np.zeros(N, dtype=bool)
            mask[0] = True
            return _Compiled(design, None, f"not a {s.name} robot: {what}", 1, 0, 0, 0, nodes, mask,
                             np.full(N, -1, dtype=np.int64), np.zeros(N, dtype=np.int64), act, gather)
        g = design_graph(design, N)
        n = g.n
        nodes[:, :DEPTH_FEATURES] = g.features[:, :DEPTH_FEATURES]
        nodes[:, DEPTH_FEATURES + S:] = g.features[:, DEPTH_FEATURES:]
        act[1:n] = True
        try:
            model = mujoco.MjModel.from_xml_string(robot_model_xml(design, s))
            qadr, vadr = self._check_layout(model, n)
        except Exception as err:  # any build error fails the design, never the caller
            return _Compiled(design, None, f"{type(err).__name__}: {err}", n, 0, 0, 0, nodes, g.mask,
                             g.parent, g.slot, act, gather)
        self.kinematics.fill_gather(gather, self._q0, self._v0, qadr, vadr, n)
        return _Compiled(design, model, "", n, model.nu, model.nq, model.nv, nodes, g.mask, g.parent,
                         g.slot, act, gather)

    def _check_layout(self, model: mujoco.MjModel, n: int) -> tuple[np.ndarray, np.ndarray]:
        """qpos / qvel addresses of the hinges of bodies ``1..n-1``; checks the layout the env
        relies on (root coordinates first, actuator ``k`` on body ``k + 1``)."""
        rq, rv = self.kinematics.root_nq, self.kinematics.root_nv
        if model.nbody != n + 1 or model.nu != n - 1:
            raise ValueError(f"model has {model.nbody - 1} bodies and {model.nu} motors for a {n}-body robot")
        jnt = model.body_jntadr[2 : n + 1]
        if (jnt < 0).any() or (model.body_jntnum[2 : n + 1] != 1).any():
            raise ValueError("every non-root body needs exactly one joint")
        qadr = model.jnt_qposadr[jnt].astype(np.int64)
        vadr = model.jnt_dofadr[jnt].astype(np.int64)
        if model.nq != rq + n - 1 or model.nv != rv + n - 1 or (qadr < rq).any():
            raise ValueError(f"unexpected joint layout: nq {model.nq}, nv {model.nv}")
        if (model.actuator_trnid[:, 0] != jnt).any():
            raise ValueError("actuator k must drive the joint of body k + 1")
        return qadr, vadr

    # -- ControlEnv ----------------------------------------------------------------------------------
    def reset(self, slots: Any, designs: Sequence[Any], seeds: Sequence[int]) -> None:
        sl = as_slots(slots, self.num_envs)
        if len(designs) != sl.size or len(seeds) != sl.size:
            raise ValueError(
                f"reset needs one design and one seed per slot; got {sl.size} slots, {len(designs)} designs, "
                f"{len(seeds)} seeds"
            )
        for slot, design, seed in zip(sl.tolist(), designs, seeds):
            self._reset_slot(slot, self._compile(design), int(seed))

    def _reset_slot(self, slot: int, c: _Compiled, seed: int) -> None:
        self._nodes[slot] = c.nodes
        self._mask[slot] = c.mask
        self._parent[slot] = c.parent
        self._slotid[slot] = c.slot
        self._act[slot] = c.act
        self._gather[slot] = c.gather
        self._n_act[slot] = max(c.nu, 1)
        self._steps[slot] = 0
        self._running[slot] = True
        self._state[slot] = 0.0
        self._failed[slot] = c.model is None
        self._errors[slot] = c.error
        self._views[slot] = None
        if c.model is None:
            self._sim[slot] = None
            return
        old = self._sim[slot]
        model = c.model
        data = old[1] if old is not None and old[0] is model else mujoco.MjData(model)
        try:
            start_pose(model, data, self.spec, np.random.default_rng(seed))
            if data.warning.number.any() or not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
                raise RuntimeError("the initial state is unstable")
        except Exception as err:  # a design that cannot even be placed fails like a build error
            self._failed[slot] = True
            self._errors[slot] = f"reset: {type(err).__name__}: {err}"
            self._sim[slot] = None
            return
        row = self._state[slot]
        qrow = row[self._q0 : self._q0 + c.nq]
        vrow = row[self._v0 : self._v0 + c.nv]
        qrow[:] = data.qpos
        np.clip(data.qvel, -self.spec.obs_velocity_clip, self.spec.obs_velocity_clip, out=vrow)
        self._sim[slot] = (model, data, data.ctrl, data.qpos, data.qvel, qrow, vrow, data.warning.number, c.n)

    def observe(self, slots: Any) -> dict[str, np.ndarray]:
        sl = as_slots(slots, self.num_envs)
        b = sl.size
        S = self.sim_width
        nodes = self._nodes[sl]  # a copy
        nodes[:, :, DEPTH_FEATURES : DEPTH_FEATURES + S] = self._state[sl[:, None, None], self._gather[sl]]
        if self.spec.phase_period is not None:
            phase = np.fmod(self._state[sl, self._q0] / self.spec.phase_period, 1.0)
            nodes[:, :, DEPTH_FEATURES] = np.where(self._mask[sl], phase[:, None], 0.0)
        stage = np.zeros((b, len(STAGES)), dtype=np.float32)
        stage[:, STAGES.index("control")] = 1.0
        return {
            "nodes": nodes,
            "node_mask": self._mask[sl],
            "parent": self._parent[sl],
            "slot": self._slotid[sl],
            "stage": stage,
            "act_mask": self._act[sl],
        }

    def _actions(self, actions: Any, b: int) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[:, :, 0]
        if a.shape != (b, self.max_nodes):
            raise ValueError(
                f"control actions must have shape ({b}, {self.max_nodes}) (one torque per node); "
                f"got {np.shape(actions)}"
            )
        a = np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(a, -1.0, 1.0)

    def step(self, slots: Any, actions: Any) -> StepResult:
        sl = as_slots(slots, self.num_envs)
        a = self._actions(actions, sl.size)
        if not self._running[sl].all():
            bad = sl[~self._running[sl]].tolist()
            raise ValueError(f"slots {bad} have no running episode (reset them first)")
        x_before, st, failed, unstable = self._simulate(sl, a)
        q = st[:, self._q0 :]
        terms = self._reward_terms(sl, a, x_before, q[:, 0], failed)
        terminated = failed | ~self.kinematics.healthy(q)
        self._steps[sl] += 1
        truncated = (self._steps[sl] >= self.max_episode_steps) & ~terminated
        self._running[sl] = ~(terminated | truncated)
        return StepResult(
            reward=total_reward(terms),
            terminated=terminated,
            truncated=truncated,
            info={
                **{f"reward_{name}": term for name, term in terms.items()},
                "design_failed": self._failed[sl].astype(np.float64),
                "unstable": unstable.astype(np.float64),
                "x_position": q[:, 0].copy(),
            },
        )

    def _simulate(self, sl: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Apply the commands ``a`` of slots ``sl`` and advance each simulation ``frame_skip``
        steps. Returns the root's x before, the slots' state rows after (velocities clipped; a
        failed slot keeps its last good state), which slots failed, and which of them went
        unstable on this step (the step raised, MuJoCo warned, or the state is not finite)."""
        x0 = self._state[sl, self._q0]  # a copy; replaced by the simulated x where there is one
        prev = self._state[sl]
        design_failed = self._failed[sl]
        bad = design_failed.copy()
        fs = self.frame_skip
        step = mujoco.mj_step
        nonzero = np.count_nonzero
        sims = self._sim
        for j, slot in enumerate(sl.tolist()):
            sim = sims[slot]
            if sim is None:
                continue
            model, data, ctrl, qpos, qvel, qrow, vrow, warn, n = sim
            x0[j] = qpos[0]
            try:
                ctrl[:] = a[j, 1:n]
                step(model, data, fs)
                qrow[:] = qpos
                vrow[:] = qvel
            except Exception:
                bad[j] = True
                continue
            if nonzero(warn):
                bad[j] = True
        st = self._state[sl]
        unstable = (~np.isfinite(st).all(axis=1) | bad) & ~design_failed
        failed = unstable | design_failed
        if failed.any():
            st[failed] = prev[failed]  # the observation after a failed step is the last good one
        v = slice(self._v0, None)
        clip = self.spec.obs_velocity_clip
        np.clip(st[:, v], -clip, clip, out=st[:, v])
        self._state[sl] = st
        return x0, st, failed, unstable

    def _reward_terms(self, sl: np.ndarray, a: np.ndarray, x_before: np.ndarray, x_after: np.ndarray,
                      failed: np.ndarray) -> dict[str, np.ndarray]:
        """The reward terms of a step, in the order they are summed (see the module docstring);
        a failed step earns only ``failure``."""
        ok = ~failed
        velocity = (x_after - x_before) / self.control_dt
        terms = {
            "forward": np.where(ok, self.forward_weight * velocity, 0.0),
            "alive": np.where(ok, self.alive_bonus, 0.0),
            "ctrl": np.zeros(sl.size),
            "failure": np.where(failed, self.failure_penalty, 0.0),
        }
        if self.ctrl_cost:
            mean_sq = np.where(self._act[sl], a * a, 0.0).sum(axis=1) / self._n_act[sl]
            terms["ctrl"] = np.where(ok, -self.ctrl_cost * mean_sq, 0.0)
        return terms

    # -- inspection ------------------------------------------------------------------------------------
    def slot_data(self, slot: int) -> tuple[mujoco.MjModel, mujoco.MjData] | None:
        """The ``(model, data)`` a slot simulates (``None`` for a failed design); for tests and
        pictures. Changing ``data.qpos``/``qvel`` takes effect at the next step; the observation
        shows the state of the last reset or step."""
        sim = self._sim[int(slot)]
        return None if sim is None else (sim[0], sim[1])

    def frame_camera(self, slot: int, camera: mujoco.MjvCamera, aspect: float = 4 / 3) -> None:
        """Point the free ``camera`` at the slot's robot for a picture of width / height
        ``aspect``: the framing of :func:`frame_view` with ``reach`` (the robot in any pose),
        taken at the first call after a reset, then following the root's x (and y in the
        horizontal tasks) at that distance, so an animation neither zooms nor loses the robot.
        No-op for a failed design."""
        sim = self._sim[int(slot)]
        if sim is None:
            return
        model, data = sim[0], sim[1]
        root = np.array([*self.kinematics.root_xy(data.qpos), 0.0])  # the xz tasks: y 0
        view = self._views[int(slot)]
        if view is None or view[0] != aspect:
            lookat, distance, az, el = frame_view(model, data, self.spec, aspect, reach=True)
            view = self._views[int(slot)] = (aspect, lookat - root, distance, az, el)
        _, offset, distance, az, el = view
        lookat = offset + root
        _set_camera(camera, lookat, distance, az, el)

    picture_at_reset = True  # render right after a reset: the design at its start pose

    def render(self, slot: int) -> np.ndarray:
        """``uint8 [H, W, 3]`` of the slot's robot as it is now, ``(W, H) = render_size`` (default
        320 x 240), from the free camera of :meth:`frame_camera`; see
        :func:`edison.tasks.robots.render.render_slot`."""
        from edison.tasks.robots.render import render_slot

        return render_slot(self, slot)

    def slot_error(self, slot: int) -> str:
        """Why the slot's design failed ("" if it did not)."""
        return self._errors[int(slot)]

    def cached_designs(self) -> int:
        return len(self._cache)
