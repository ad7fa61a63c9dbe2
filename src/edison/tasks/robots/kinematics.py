"""What the plane of a robot task decides, in one object per plane.

A :class:`~edison.tasks.robots.specs.RobotSpec` names its plane (``spec.plane``);
:func:`kinematics` picks the matching :class:`Kinematics` once, and the rest of
:mod:`edison.tasks.robots` asks it instead of testing the plane's name:

* ``"xz"`` (:class:`VerticalPlane`, 2D Locomotion and Gap Crosser): gravity in the plane; the
  root slides along x and z and turns about y; bones are ``(a, 0, b)``.
* ``"xy"`` (:class:`HorizontalPlane`, Swimmer): a horizontal plane in a fluid, no ground; the
  root slides along x and y and turns about z; bones are ``(a, b, 0)``.
* ``"3d"`` (:class:`FreeRoot`, 3D Locomotion): a free root (position and unit quaternion),
  bones in the root's horizontal plane ``(a, b, 0)``.

Each owns the root's joints (their MJCF description and their share of ``qpos`` / ``qvel``),
the simulation features of the control observation (which ``qpos`` / ``qvel`` entries, in which
columns, and their bounds), how the root is placed at the start of an episode, the healthy test
of the episode's end, and the camera's plane-dependent placement. The numbers of the tests
(heights, angles) are the spec's; the kinematics only says which coordinates they apply to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from edison.tasks.robots.specs import RobotSpec, get_spec

__all__ = ["FreeRoot", "HorizontalPlane", "Kinematics", "RootJoint", "VerticalPlane", "kinematics"]


@dataclass(frozen=True)
class RootJoint:
    """One joint of the root body in the MJCF model: ``kind`` ``"slide"``, ``"hinge"`` or
    ``"free"``, ``axis`` as MJCF writes it (``None`` for the free joint), and ``ref_axis``: for
    a slide, the component of ``spec.root_pos`` that is its reference (so its ``qpos`` is the
    world coordinate)."""

    name: str
    kind: str
    axis: str | None = None
    ref_axis: int | None = None


class Kinematics:
    """The plane-dependent part of a robot task (see the module docstring); one per spec, from
    :func:`kinematics`.

    Class data of every plane:

    ``plane``          the spec's name of the plane;
    ``root_joints``    the root's joints, in ``qpos`` order (:class:`RootJoint`);
    ``root_nq``        ``qpos`` entries of the root joints (they come first in ``qpos``);
    ``root_nv``        ``qvel`` entries of the root joints;
    ``offset_axes``    the world axes of a bone's two in-plane components (attributes
                       ``offset_a`` and ``offset_b``);
    ``height_index``   the ``qpos`` entry of the root's height (``None``: no gravity, no ground);
    ``root_features``  the root's simulation features: ``("q", k)`` is ``qpos[k]``, ``("v", k)``
                       the clipped ``qvel[k]``, in column order;
    ``hinge_columns``  the columns of a limb's hinge angle and hinge velocity;
    ``width``          simulation features per node, before the phase column;
    ``unit_q``         root ``qpos`` entries bounded by 1 in magnitude (a unit quaternion);
    ``track_camera``   ``(pos, xyaxes)`` of the MJCF tracking camera in the root body;
    ``view_angles``    ``(azimuth, elevation)`` in degrees of the free camera of the pictures.
    """

    plane: str
    root_joints: tuple[RootJoint, ...]
    root_nq: int
    root_nv: int
    offset_axes: tuple[int, int]
    height_index: int | None
    root_features: tuple[tuple[str, int], ...]
    hinge_columns: tuple[int, int]
    width: int
    unit_q: tuple[int, ...] = ()
    track_camera: tuple[str, str]
    view_angles: tuple[float, float]

    def __init__(self, spec: RobotSpec):
        self.spec = spec
        #: 1 where the spec observes the gait phase (column 0 of every body), else 0
        self.lead = 1 if spec.phase_period is not None else 0

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec.name!r})"

    # -- observations -------------------------------------------------------------------------------
    @property
    def sim_width(self) -> int:
        """``S``: simulation features per node (the phase column, where observed, included)."""
        return self.lead + self.width

    def fill_gather(self, gather: np.ndarray, q0: int, v0: int, qadr: np.ndarray, vadr: np.ndarray, n: int) -> None:
        """Write into ``gather`` (int64 ``[N, S]``) the column of a state row (``qpos`` from
        ``q0``, clipped ``qvel`` from ``v0``) that each simulation feature of the ``n`` bodies
        reads; ``qadr`` / ``vadr`` are the hinge addresses of bodies ``1..n-1``. Columns left at
        0 read the state row's constant 0 (and the phase column is filled when observed)."""
        o = self.lead
        base = {"q": q0, "v": v0}
        gather[0, o : o + len(self.root_features)] = [base[kind] + k for kind, k in self.root_features]
        cq, cv = self.hinge_columns
        gather[1:n, o + cq] = q0 + qadr
        gather[1:n, o + cv] = v0 + vadr

    def sim_bounds(self, velocity_clip: float) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` float32 ``[2, S]`` of the simulation features of the root (row 0) and
        of every other body (row 1): positions and angles unbounded, velocities
        ``+/- velocity_clip``, the quaternion and the phase ``+/- 1``, and ``[-1, 1]`` for
        features that are always 0."""
        S, o, c = self.sim_width, self.lead, float(velocity_clip)
        lo = np.full((2, S), -1.0, dtype=np.float32)
        hi = np.full((2, S), 1.0, dtype=np.float32)

        def put(row: int, col: int, bound: float) -> None:
            lo[row, o + col], hi[row, o + col] = -bound, bound

        for col, (kind, k) in enumerate(self.root_features):
            put(0, col, c if kind == "v" else 1.0 if k in self.unit_q else np.inf)
        cq, cv = self.hinge_columns
        put(1, cq, np.inf)
        put(1, cv, c)
        return lo, hi

    # -- episodes ---------------------------------------------------------------------------------------
    def place_root(self, qpos: np.ndarray) -> None:
        """Put the root of ``qpos`` (the start pose, after any reset noise) where the task
        starts it, in place. Planar roots stay where ``qpos0`` and the noise put them."""

    def upright(self, q: np.ndarray) -> np.ndarray:
        """bool ``[B]``: the orientation test of the episode's end on ``qpos`` rows ``q``."""
        return np.ones(q.shape[0], dtype=bool)

    def healthy(self, q: np.ndarray) -> np.ndarray:
        """bool ``[B]``: the episode goes on from ``qpos`` rows ``q`` ``[B, >= root_nq]``: the
        orientation test and ``min_height < height < max_height`` (a ``None`` bound, or no
        height, skips a test)."""
        s = self.spec
        ok = self.upright(q)
        if self.height_index is not None:
            h = q[:, self.height_index]
            if s.min_height is not None:
                ok &= h > s.min_height
            if s.max_height is not None:
                ok &= h < s.max_height
        return ok

    # -- pictures ---------------------------------------------------------------------------------------
    @property
    def grounded(self) -> bool:
        """Whether the robot stands on a ground (gravity along -z), so that nothing goes below
        it and a picture shows a strip of it."""
        return self.height_index is not None

    @property
    def vertical(self) -> bool:
        """Whether the bones' plane holds the vertical (gravity in the plane), so that a drawing
        projected on it (:attr:`offset_axes`) sees the robot from the side, over its ground."""
        return 2 in self.offset_axes

    def root_xy(self, qpos: np.ndarray) -> tuple[float, float]:
        """The root's world x and y (the root joints' ``qpos`` are world coordinates)."""
        return float(qpos[0]), float(qpos[1])


class VerticalPlane(Kinematics):
    """``"xz"``: root ``[angle, height, angular velocity, vz, vx]``, limbs ``[q, 0, qdot, 0, 0]``;
    healthy while the root hinge angle is below ``spec.max_root_angle_deg`` in magnitude."""

    plane = "xz"
    root_joints = (
        RootJoint("root_x", "slide", "1 0 0", 0),
        RootJoint("root_z", "slide", "0 0 1", 2),
        RootJoint("root_rot", "hinge", "0 1 0"),
    )
    root_nq = root_nv = 3
    offset_axes = (0, 2)
    height_index = 1
    root_features = (("q", 2), ("q", 1), ("v", 2), ("v", 1), ("v", 0))
    hinge_columns = (0, 2)
    width = 5
    track_camera = ("0 -4 0", "1 0 0 0 0 1")
    view_angles = (90.0, -15.0)  # from -y, slightly down

    def upright(self, q: np.ndarray) -> np.ndarray:
        ok = super().upright(q)
        if self.spec.max_root_angle_deg is not None:
            ok &= np.abs(q[:, 2]) < math.radians(self.spec.max_root_angle_deg)
        return ok

    def root_xy(self, qpos: np.ndarray) -> tuple[float, float]:
        return float(qpos[0]), 0.0


class HorizontalPlane(Kinematics):
    """``"xy"``: root ``[angle, vx, vy, angular velocity]``, limbs ``[q, qdot, 0, 0]``; no
    healthy test (nothing to fall over)."""

    plane = "xy"
    root_joints = (
        RootJoint("root_x", "slide", "1 0 0", 0),
        RootJoint("root_y", "slide", "0 1 0", 1),
        RootJoint("root_rot", "hinge", "0 0 1"),
    )
    root_nq = root_nv = 3
    offset_axes = (0, 1)
    height_index = None
    root_features = (("q", 2), ("v", 0), ("v", 1), ("v", 2))
    hinge_columns = (0, 1)
    width = 4
    track_camera = ("0 -1 7", "1 0 0 0 1 0")
    view_angles = (90.0, -89.0)  # from above


class FreeRoot(Kinematics):
    """``"3d"``: root ``[z, quaternion (4), qvel (6), 0, 0]``, limbs ``[0 x 11, q, qdot]``; the
    root starts at height ``spec.reset_root_z`` with its quaternion renormalised, and is healthy
    while its tilt (the angle between its z axis and the world's) is below ``spec.max_tilt_deg``."""

    plane = "3d"
    root_joints = (RootJoint("root_free", "free"),)
    root_nq, root_nv = 7, 6
    offset_axes = (0, 1)
    height_index = 2
    root_features = (("q", 2), ("q", 3), ("q", 4), ("q", 5), ("q", 6)) + tuple(("v", k) for k in range(6))
    hinge_columns = (11, 12)
    width = 13
    unit_q = (3, 4, 5, 6)
    track_camera = ("0 -6 3", "1 0 0 0 0.447 0.894")
    view_angles = (90.0, -30.0)  # from higher up

    def place_root(self, qpos: np.ndarray) -> None:
        if self.spec.reset_root_z is not None:
            qpos[2] = self.spec.reset_root_z
        qpos[3:7] /= np.linalg.norm(qpos[3:7])

    def upright(self, q: np.ndarray) -> np.ndarray:
        ok = super().upright(q)
        if self.spec.max_tilt_deg is not None:
            w, qx, qy, qz = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
            # the z component of the root's z axis: the cosine of the tilt
            zz = (w * w + qz * qz - qx * qx - qy * qy) / np.maximum(w * w + qx * qx + qy * qy + qz * qz, 1e-12)
            ok &= zz > math.cos(math.radians(self.spec.max_tilt_deg))
        return ok


_PLANES: dict[str, type[Kinematics]] = {k.plane: k for k in (VerticalPlane, HorizontalPlane, FreeRoot)}


@lru_cache(maxsize=None)
def _for_spec(spec: RobotSpec) -> Kinematics:
    try:
        cls = _PLANES[spec.plane]
    except KeyError:
        raise ValueError(f"{spec.name}: unknown plane {spec.plane!r}; choose one of: {', '.join(_PLANES)}") from None
    return cls(spec)


def kinematics(spec: RobotSpec | str) -> Kinematics:
    """The kinematics of the spec's plane (one object per spec, built once)."""
    return _for_spec(get_spec(spec))
