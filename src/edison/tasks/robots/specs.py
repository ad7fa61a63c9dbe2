"""Every number of the four robot tasks, in one frozen :class:`RobotSpec` per task.

The tasks follow the Transform2Act setup; the EDiSon paper (appendix E) overrides it where the two
differ. Where a value is the paper's and the reference's differs, the comment says so.

Conventions used by the rest of :mod:`edison.tasks.robots`:

* ``plane`` is ``"xz"`` (2D Locomotion, Gap Crosser: gravity in the plane, hinges about y),
  ``"xy"`` (Swimmer: horizontal plane in a fluid, hinges about z) or ``"3d"`` (3D Locomotion:
  free root, bones in the horizontal xy plane, horizontal hinge axes).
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
  plus ``alive_bonus`` per step, minus ``ctrl_cost * mean(ctrl**2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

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
    """

    parent: int
    offset: tuple[float, float] | None
    radius: float | None
    ext_start: float | None
    gear: float | None


@dataclass(frozen=True)
class GapTerrain:
    """Periodic platforms with gaps between them (Gap Crosser).

    Platform ``k`` (``k = 0, 1, ...``) is centred at ``x = k * period`` and is
    ``period - gap_width`` wide, so gap ``k`` spans
    ``[k * period + w / 2, (k + 1) * period - w / 2]`` with ``w = period - gap_width``
    (gap 0: 1.12 .. 2.08). The robot starts at ``x = 0``, the middle of platform 0, which also
    reaches ``back`` metres behind it. Platforms are boxes from ``bottom`` up to ``top``; a plane
    at ``bottom`` closes the pits. Platforms continue for ``length`` metres ahead of the start
    (200 m, beyond anything a 1000-step episode at 8 ms covers at the best reported speeds of
    about 15 m/s).
    """

    gap_width: float = 0.96
    period: float = 3.2
    top: float = 0.5
    bottom: float = -1.5  # the reference's height field sits at z = -1.5 with 2 m of relief
    length: float = 200.0
    back: float = 10.0
    half_depth_y: float = 1.0  # half extent of the boxes across the plane of motion

    @property
    def platform_width(self) -> float:
        return self.period - self.gap_width

    @property
    def n_platforms(self) -> int:
        return int(math.ceil((self.length + self.platform_width / 2) / self.period)) + 1

    def platforms(self) -> list[tuple[float, float]]:
        """``(x_start, x_end)`` of each platform, in order."""
        w = self.platform_width
        out = []
        for k in range(self.n_platforms):
            lo = k * self.period - w / 2
            if k == 0:
                lo = -self.back
            out.append((lo, k * self.period + w / 2))
        return out

    def gaps(self) -> list[tuple[float, float]]:
        """``(x_start, x_end)`` of each gap between consecutive platforms."""
        p = self.platforms()
        return [(p[k][1], p[k + 1][0]) for k in range(len(p) - 1)]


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
    terminate_nonfinite: bool = True
    reset_noise: float = 0.005  # U(-r, r) added to qpos0 and to the zero qvel
    reset_root_z: float | None = None  # 3D: root height set after the noise
    reset_raise_until_free: bool = False  # Gap: raise the root until no contact with the ground
    reset_raise_step: float = 0.05
    alive_bonus: float = 0.0
    ctrl_cost: float = 0.0
    phase_period: float | None = None  # Gap: the root observation adds frac(x / phase_period)
    obs_velocity_clip: float = 10.0

    # -- derived ------------------------------------------------------------------------------------
    @property
    def control_dt(self) -> float:
        return self.timestep * self.frame_skip

    @property
    def add_max_depth(self) -> int:
        return self.new_body_max_depth - 1

    @property
    def n_root_children(self) -> int:
        """Children of the root in the seed; the root never adds and depth-1 bodies never go."""
        return sum(1 for b in self.seed if b.parent == 0)


# The 2D hopper-like seed: root at z 1.25 whose bone runs down to z 1.05 with a 0.2 overhang
# (the torso capsule 1.45 -> 1.05), and one limb 1.05 -> 0.6; both radius 0.05, limb gear 200.
_XZ_SEED = (
    SeedBody(parent=-1, offset=(0.0, -0.2), radius=0.05, ext_start=0.2, gear=None),
    SeedBody(parent=0, offset=(0.0, -0.45), radius=0.05, ext_start=0.0, gear=200.0),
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
        SeedBody(parent=0, offset=(0.0, -1.0), radius=0.08, ext_start=0.0, gear=150.0),
    ),
    reset_noise=0.1,
    ctrl_cost=1e-4,
)

_LEG = 0.4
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
        "(+/-0.4, +/-0.4, 0), r 0.08, horizontal hinges perpendicular to the leg, range "
        "+/-30 deg, gear 150; no self-collision"
    ),
    root_pos=(0.0, 0.0, 0.4),
    seed=(
        SeedBody(parent=-1, offset=None, radius=None, ext_start=None, gear=None),
        SeedBody(parent=0, offset=(_LEG, _LEG), radius=0.08, ext_start=0.0, gear=150.0),
        SeedBody(parent=0, offset=(-_LEG, _LEG), radius=0.08, ext_start=0.0, gear=150.0),
        SeedBody(parent=0, offset=(-_LEG, -_LEG), radius=0.08, ext_start=0.0, gear=150.0),
        SeedBody(parent=0, offset=(_LEG, -_LEG), radius=0.08, ext_start=0.0, gear=150.0),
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
    seed_description=LOCOMOTION2D.seed_description + "; starts on a platform of top z 0.5",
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
