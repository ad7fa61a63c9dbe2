"""Every number of the four robot tasks, in one frozen :class:`RobotSpec` per task.

The tasks follow the Transform2Act setup; the EDiSon paper (appendix E) overrides it where the two
differ. Where a value is the paper's and the reference's differs, the comment says so.

Conventions used by the rest of :mod:`edison.tasks.robots`:

* ``plane`` is ``"xz"`` (2D Locomotion, Gap Crosser: gravity in the plane, hinges about y),
  ``"xy"`` (Swimmer: horizontal plane in a fluid, hinges about z) or ``"3d"`` (3D Locomotion:
  free root, bones in the horizontal xy plane, horizontal hinge axes); what each plane decides
  (root joints, observed coordinates, healthy test, camera) is its
  :func:`~edison.tasks.robots.kinematics.kinematics`.
* Bounds are closed intervals ``(lower, upper)``; the bone-offset bound applies to each of the
  two in-plane components.
* Body depth: the root has depth 0. ``max_depth`` (4) is the size of the depth one-hot, so
  depths are 0..3; a body may add a child only if ``add_min_depth <= depth <= add_max_depth``
  (1..2), so new bodies are at most at depth ``new_body_max_depth`` (3).
* Termination (the reference's form): the episode goes on while
  ``min_height < height < max_height`` and ``|root angle| < max_root_angle_deg`` (planar tasks:
  the root hinge angle) and ``tilt < max_tilt_deg`` (3D: the angle between the root's z axis and
  the world's z axis) and the state is finite; ``None`` disables a test. Every task is also cut
  by the time limit ``max_episode_steps``.
* Forward reward: the signed ``(x_after - x_before) / control_dt`` (the paper writes
  ``|x_{t+1} - x_t|``; read as the usual signed progress, which is what the reference computes),
  plus ``alive_bonus`` per step, minus ``ctrl_cost * mean(ctrl**2)``; these two are the defaults
  of the task arguments of the same names (:class:`~edison.tasks.robots.task.RobotTask`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "GAPCROSSER",
    "LOCOMOTION2D",
    "LOCOMOTION3D",
    "SPECS",
    "SWIMMER",
    "GapTerrain",
    "RobotSpec",
    "SeedBody",
    "get_spec",
]


@dataclass(frozen=True)
class SeedBody:
    """One body of a seed design, in physical units (metres, gear ratio).

    ``offset`` is the in-plane bone vector from the body's start to its end (components in the
    task's plane: (x, z) for ``"xz"``, (x, y) otherwise). Attributes a body does not use are
    ``None`` (the root's gear: the root has no motor; every attribute of the 3D root sphere).
    ``axis`` is the hinge axis (``None`` for the root), as the reference's seed file writes it;
    every body later grown from this one keeps it (see :func:`~edison.tasks.robots.body.hinge_axes`).
    """

    parent: int
    offset: tuple[float, float] | None
    radius: float | None
    ext_start: float | None
    gear: float | None
    axis: tuple[float, float, float] | None = None


# Matplotlib's "Greens" colour map, red channel, at its nine stops 0, 1/8, ..., 1 (0-255). Transform2Act's
# terrain image is this map reversed (high ground light), and MuJoCo builds a height field from a PNG's
# red channel, so the red channel of the colour map shapes the lips of the gaps.
_GREENS_RED = (247.0, 229.0, 199.0, 161.0, 116.0, 65.0, 35.0, 0.0, 0.0)


@dataclass(frozen=True)
class GapTerrain:
    """Transform2Act's Gap Crosser ground: one height field, placed twice along x.

    Transform2Act (``assets/mujoco_envs/gap.xml``) loads the height field ``floor`` (size
    ``32 32 2 0.1``: half extents 32 m, relief 2 m, base 0.1 m) from the image
    ``assets/mujoco_terrains/gap_terrain.png`` and places it at ``x = 17`` and ``x = 49``,
    ``z = -1.5``: ground from ``x = -15`` to ``x = 81`` (nothing beyond), tops at z 0.5, pits down
    to z -1.5, overlapping where ``17 <= x <= 49`` (there the higher copy counts). The image is
    496 x 369 pixels, every row the same: a square wave of platforms (70 % of each period) and
    gaps (30 %), drawn by matplotlib with the ``Greens_r`` colour map and anti-aliased edges.
    MuJoCo reads the red channel, scales it to ``[0, 1]`` and puts column ``c`` at
    ``x = -32 + c * 64 / 495`` of each copy, linear between columns.

    This class rebuilds that profile instead of shipping the image: column ``c``'s value is the
    share of the window ``[c + 0.5 - filter_px / 2, c + 0.5 + filter_px / 2]`` covered by the
    platforms ``[first_rise_px + k * period_px, ... + platform_px]``, mapped through the red
    channel of ``Greens_r`` and scaled to ``[0, 1]``. The four numbers are fitted to the image's
    red channel, which they reproduce to 2.2/246 in every column (0 or 1 exactly on the 80 % of
    columns that are flat). On the ground that makes gaps with sloped lips: 1.10-1.29 m wide at
    the top, 0.81-1.00 m at mid-depth, 0.58-0.78 m at the bottom, the first lip at x = 0.774;
    a period of ``period_px * 64 / 495`` = 3.2145 m (the image's 24.862 pixels per 3.2 m gap
    period meet MuJoCo's 495 column steps over 64 m). The EDiSon paper (E.1.4) describes the same
    terrain as gaps 0.96 m wide every 3.2 m at height 0.5: the nominal square wave.

    The surface does not depend on y, but MuJoCo makes contacts per grid cell, so the row spacing
    changes the contact forces. The image's 369 rows over 64 m put a row line at y = 0 and one
    every 64/368 m; here ``nrow`` rows keep that spacing and that line over a strip of
    ``2 * half_y`` (robots of these tasks stay at y = 0), which simulates the same as the full
    field (to 1e-11 m over 600 control steps) with a model 30 times smaller.
    """

    half_x: float = 32.0
    half_y: float = 5 * 64.0 / 368  # five of the image's rows on each side of y = 0
    relief: float = 2.0
    base: float = 0.1
    copies_x: tuple[float, ...] = (17.0, 49.0)
    z: float = -1.5
    ncol: int = 496
    nrow: int = 11
    first_rise_px: float = 6.8373
    period_px: float = 24.8620
    platform_px: float = 17.4058
    filter_px: float = 1.24
    red_channel: bool = True  # False: the coverage itself (straight lips)

    @property
    def top(self) -> float:
        return self.z + self.relief

    @property
    def bottom(self) -> float:
        return self.z

    @property
    def x_start(self) -> float:
        return min(self.copies_x) - self.half_x

    @property
    def x_end(self) -> float:
        return max(self.copies_x) + self.half_x

    @property
    def column_step(self) -> float:
        return 2.0 * self.half_x / (self.ncol - 1)

    @property
    def period(self) -> float:
        """The period of the gaps on the ground, in metres."""
        return self.period_px * self.column_step

    def profile(self) -> np.ndarray:
        """``float64 [ncol]``: each column's elevation in ``[0, 1]`` (0: pit bottom, 1: top)."""
        centre = np.arange(self.ncol) + 0.5
        lo, hi = centre - self.filter_px / 2, centre + self.filter_px / 2
        k = np.arange(
            math.floor((lo[0] - self.first_rise_px - self.platform_px) / self.period_px),
            math.ceil((hi[-1] - self.first_rise_px) / self.period_px) + 1,
        )
        rise = self.first_rise_px + k * self.period_px
        cover = np.clip(
            np.minimum(hi[:, None], rise[None, :] + self.platform_px) - np.maximum(lo[:, None], rise[None, :]),
            0.0,
            None,
        ).sum(axis=1) / self.filter_px
        cover = np.clip(np.round(cover, 12), 0.0, 1.0)
        if self.red_channel:
            stops = np.linspace(0.0, 1.0, len(_GREENS_RED))
            cover = np.interp(1.0 - cover, stops, _GREENS_RED)
        lo_v, hi_v = cover.min(), cover.max()
        return (cover - lo_v) / (hi_v - lo_v) if hi_v > lo_v else np.zeros_like(cover)

    def height(self, x) -> np.ndarray:
        """Ground height at ``x`` (any shape); ``-inf`` where there is no ground."""
        x = np.asarray(x, dtype=np.float64)
        cols = np.linspace(-self.half_x, self.half_x, self.ncol)
        prof = self.z + self.relief * self.profile()
        out = np.full(x.shape, -np.inf)
        for cx in self.copies_x:
            inside = np.abs(x - cx) <= self.half_x
            out = np.where(inside, np.maximum(out, np.interp(x - cx, cols, prof)), out)
        return out

    def gaps(self, z_level: float | None = None, resolution: float = 1e-3) -> list[tuple[float, float]]:
        """``(x_start, x_end)`` of each stretch of ground lower than ``z_level`` (default: just
        below the top), found on a grid of ``resolution`` metres; stretches cut by the ends of the
        ground are left out."""
        level = self.top - 1e-3 if z_level is None else float(z_level)
        x = np.arange(self.x_start, self.x_end + resolution / 2, resolution)
        low = self.height(x) < level
        step = np.diff(low.astype(np.int8))
        starts = np.flatnonzero(step == 1) + 1  # first low sample of each run
        ends = np.flatnonzero(step == -1)  # last low sample of each run
        if low[0]:
            ends = ends[1:]
        return [(float(x[a] - resolution / 2), float(x[b] + resolution / 2)) for a, b in zip(starts, ends)]


@dataclass(frozen=True)
class RobotSpec:
    """The settings of one robot design task (see the module docstring for the conventions)."""

    name: str
    plane: str  # "xz" | "xy" | "3d"

    # -- simulation ---------------------------------------------------------------------------
    timestep: float
    frame_skip: int = 4
    integrator: str = "RK4"
    max_episode_steps: int = 1000
    fluid_density: float = 0.0
    fluid_viscosity: float = 0.0

    # -- learning -----------------------------------------------------------------------------
    gamma: float = 0.995
    skeleton_steps: int = 5
    # The paper's table: 5 attribute-transform steps (the reference code runs 1).
    attribute_steps: int = 5

    # -- design space -------------------------------------------------------------------------
    offset_bounds: tuple[float, float] = (-0.5, 0.5)
    radius_bounds: tuple[float, float] = (0.03, 0.08)
    ext_start_bounds: tuple[float, float] = (0.0, 0.5)
    gear_bounds: tuple[float, float] = (20.0, 400.0)
    max_children: int = 3
    max_depth: int = 4
    new_body_max_depth: int = 3
    add_min_depth: int = 1
    remove_min_depth: int = 2
    root_offset: bool = True  # False: the root's bone has zero length (3D: children at its centre)

    # -- joints -------------------------------------------------------------------------------
    joint_armature: float = 1.0
    joint_damping: float = 1.0
    joint_range_deg: float = 360.0  # limb hinge range +/- this
    root_joint_armature: float = 0.0
    root_joint_damping: float = 0.0

    # -- geoms and contacts -------------------------------------------------------------------
    contacts: bool = True  # any contacts at all
    self_collision: bool = True  # robot geoms collide with each other (parent-child pairs never)
    geom_condim: int = 1
    geom_density: float = 1000.0
    geom_margin: float = 0.001
    geom_solimp: tuple[float, float, float] | None = None
    geom_solref: tuple[float, float] | None = None
    root_friction: float = 1.0
    limb_friction: float = 1.0
    floor: bool = True  # a floor plane at z = 0 (Gap Crosser: the terrain instead)
    floor_condim: int = 3
    terrain: GapTerrain | None = None

    # -- seed design ----------------------------------------------------------------------------
    seed_description: str = ""
    root_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: tuple[SeedBody, ...] = ()
    root_sphere_radius: float | None = None  # 3D: the root is a sphere of this radius

    # -- episode ----------------------------------------------------------------------------------
    min_height: float | None = None
    max_height: float | None = None
    max_root_angle_deg: float | None = None
    max_tilt_deg: float | None = None
    reset_noise: float = 0.005  # U(-r, r) added to qpos0 and to the zero qvel
    reset_root_z: float | None = None  # 3D: root height set after the noise
    # Gap: raise the root in steps of reset_raise_step until no robot geom touches the ground
    # (Transform2Act's gap.py); every other task starts where qpos0 and the noise put it (its
    # hopper.py raises only with env_init_height, which is off).
    reset_raise_until_free: bool = False
    reset_raise_step: float = 0.05
    alive_bonus: float = 0.0
    ctrl_cost: float = 0.0
    phase_period: float | None = None  # Gap: the root observation adds x / P - trunc(x / P), P this
    obs_velocity_clip: float = 10.0

    # -- derived ------------------------------------------------------------------------------------
    @property
    def control_dt(self) -> float:
        return self.timestep * self.frame_skip

    @property
    def add_max_depth(self) -> int:
        return self.new_body_max_depth - 1

    @property
    def ground_height(self) -> float:
        """The height of the ground's top: the terrain's top where there is one, else the
        floor's ``z = 0``."""
        return self.terrain.top if self.terrain is not None else 0.0

    @property
    def n_root_children(self) -> int:
        """Children of the root in the seed; the root never adds and depth-1 bodies never go."""
        return sum(1 for b in self.seed if b.parent == 0)


# The 2D hopper-like seed: root at z 1.25 whose bone runs down to z 1.05 with a 0.2 overhang
# (the torso capsule 1.45 -> 1.05), and one limb 1.05 -> 0.6; both radius 0.05, limb gear 200,
# limb hinge about -y (the reference's hopper.xml and gap.xml: axis "0 -1 0").
_XZ_SEED = (
    SeedBody(parent=-1, offset=(0.0, -0.2), radius=0.05, ext_start=0.2, gear=None),
    SeedBody(parent=0, offset=(0.0, -0.45), radius=0.05, ext_start=0.0, gear=200.0, axis=(0.0, -1.0, 0.0)),
)

LOCOMOTION2D = RobotSpec(
    name="locomotion2d",
    plane="xz",
    timestep=0.002,
    gamma=0.995,
    offset_bounds=(-0.5, 0.5),
    radius_bounds=(0.03, 0.08),
    ext_start_bounds=(0.0, 0.5),
    gear_bounds=(20.0, 400.0),
    max_children=3,
    geom_solimp=(0.8, 0.8, 0.01),
    geom_solref=(0.02, 1.0),
    root_friction=0.9,
    limb_friction=2.0,
    seed_description=(
        "root at z 1.25 (slide x, slide z, unactuated hinge y) with the torso capsule "
        "z 1.45 -> 1.05, r 0.05; one limb (hinge y) capsule 1.05 -> 0.6, r 0.05, friction 2.0, "
        "gear 200"
    ),
    root_pos=(0.0, 0.0, 1.25),
    seed=_XZ_SEED,
    min_height=0.7,  # the paper's E.1.1 (the reference's default is the same)
    max_height=2.0,
    max_root_angle_deg=20.0,
    reset_noise=0.005,
    alive_bonus=1.0,
)

SWIMMER = RobotSpec(
    name="swimmer",
    plane="xy",
    timestep=0.01,
    fluid_density=4000.0,
    fluid_viscosity=0.1,
    gamma=0.995,
    offset_bounds=(-1.5, 1.5),
    radius_bounds=(0.06, 0.20),
    ext_start_bounds=(0.0, 0.2),
    gear_bounds=(20.0, 300.0),
    max_children=3,
    joint_armature=0.1,
    joint_damping=0.0,
    joint_range_deg=100.0,
    root_joint_armature=0.1,  # the reference's joint default applies to the root joints too
    root_joint_damping=0.0,
    contacts=False,
    self_collision=False,
    geom_density=1000.0,
    floor=False,
    seed_description=(
        "root (slide x, slide y, hinge z) with a capsule along -y of length 1; one child capsule "
        "along -y of length 1 (hinge z, range +/-100 deg, gear 150); r 0.08, density 1000; "
        "armature 0.1; no contacts"
    ),
    root_pos=(0.0, 0.0, 0.0),
    seed=(
        SeedBody(parent=-1, offset=(0.0, -1.0), radius=0.08, ext_start=0.0, gear=None),
        SeedBody(parent=0, offset=(0.0, -1.0), radius=0.08, ext_start=0.0, gear=150.0, axis=(0.0, 0.0, 1.0)),
    ),
    reset_noise=0.1,
    ctrl_cost=1e-4,
)

_LEG = 0.4
_AX = 0.707107  # the reference's ant.xml writes the legs' hinge axes with six decimals
LOCOMOTION3D = RobotSpec(
    name="locomotion3d",
    plane="3d",
    timestep=0.01,
    gamma=0.995,
    offset_bounds=(-0.5, 0.5),
    radius_bounds=(0.03, 0.10),
    ext_start_bounds=(0.0, 0.2),
    gear_bounds=(20.0, 400.0),
    # The reference's 2 children per body; the paper's E.1.2 says three, but the reachable count
    # of 29 bodies in 5 steps (facts) holds for 2 only (three would give 53).
    max_children=2,
    root_offset=False,
    joint_range_deg=30.0,
    self_collision=False,
    geom_condim=3,
    geom_density=5.0,  # the reference's geom default (root sphere and legs alike)
    geom_margin=0.01,
    root_friction=1.0,
    limb_friction=1.0,
    seed_description=(
        "root sphere r 0.25 (free joint), density 5; four legs, capsules from the centre to "
        "(+/-0.4, +/-0.4, 0), r 0.08, horizontal hinges perpendicular to the leg (every body "
        "grown from a leg keeps its axis), range +/-30 deg, gear 150; no self-collision"
    ),
    root_pos=(0.0, 0.0, 0.4),
    seed=(
        SeedBody(parent=-1, offset=None, radius=None, ext_start=None, gear=None),
        SeedBody(parent=0, offset=(_LEG, _LEG), radius=0.08, ext_start=0.0, gear=150.0, axis=(-_AX, _AX, 0.0)),
        SeedBody(parent=0, offset=(-_LEG, _LEG), radius=0.08, ext_start=0.0, gear=150.0, axis=(-_AX, -_AX, 0.0)),
        SeedBody(parent=0, offset=(-_LEG, -_LEG), radius=0.08, ext_start=0.0, gear=150.0, axis=(_AX, -_AX, 0.0)),
        SeedBody(parent=0, offset=(_LEG, -_LEG), radius=0.08, ext_start=0.0, gear=150.0, axis=(_AX, _AX, 0.0)),
    ),
    root_sphere_radius=0.25,
    min_height=0.0,
    max_height=2.0,
    max_tilt_deg=60.0,
    reset_noise=0.1,
    reset_root_z=0.4,
    ctrl_cost=1e-4,
)

# Gap Crosser is 2D Locomotion over gaps: the same body, bounds and contacts, with its own
# terrain, discount, height limit, alive bonus and phase observation.
GAPCROSSER = replace(
    LOCOMOTION2D,
    name="gapcrosser",
    gamma=0.999,
    floor=False,
    terrain=GapTerrain(),
    seed_description=LOCOMOTION2D.seed_description + "; starts on ground of top z 0.5, 0.77 m before the first gap",
    min_height=1.0,  # the paper's E.1.4 (the reference's configuration agrees)
    # The facts list no upper bound for Gap Crosser; the reference's code applies its default 2.0.
    max_height=2.0,
    reset_raise_until_free=True,
    alive_bonus=0.1,
    phase_period=3.2,
)

SPECS: dict[str, RobotSpec] = {
    s.name: s for s in (SWIMMER, LOCOMOTION2D, LOCOMOTION3D, GAPCROSSER)
}


def get_spec(spec: RobotSpec | str) -> RobotSpec:
    """The spec itself, or the registered spec of that name (``ValueError`` if unknown)."""
    if isinstance(spec, RobotSpec):
        return spec
    if isinstance(spec, str) and spec in SPECS:
        return SPECS[spec]
    raise ValueError(f"unknown robot spec {spec!r}; choose one of: {', '.join(sorted(SPECS))}")
