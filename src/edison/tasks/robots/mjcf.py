"""MJCF models of robot designs, written for today's MuJoCo (local coordinates only).

Layout of a compiled model (names are deterministic, ``i`` is the body's index in the robot):

* Bodies nest as the design's tree: body ``b{i}``. The root body sits at ``spec.root_pos``; every
  other body's frame is at its start, i.e. at its parent's bone end, so its ``pos`` (relative to
  the parent's frame) is the parent's bone vector. At ``qpos0`` all body frames are aligned with
  the world, and MuJoCo's body id of ``b{i}`` is ``i + 1`` (the canonical order is depth-first).
* Root joints (:attr:`~edison.tasks.robots.kinematics.Kinematics.root_joints`): ``"xz"`` tasks
  ``root_x`` (slide x), ``root_z`` (slide z, ``ref`` = the root's start height, so its qpos is
  the root height) and ``root_rot`` (hinge y, unactuated); ``"xy"``: ``root_x``, ``root_y``,
  ``root_rot`` (hinge z); ``"3d"``: ``root_free``. So qpos starts with the root's coordinates,
  then one hinge angle per non-root body in body order.
* Every non-root body: hinge ``j{i}`` at its start (axis from
  :func:`~edison.tasks.robots.body.hinge_axes`), range ``+/- spec.joint_range_deg``, and a motor
  ``m{i}`` on it with the body's gear and ``ctrlrange [-1, 1]``; actuator ``k`` drives body
  ``k + 1``.
* Geom ``g{i}``: a capsule from ``start - ext_start * d`` to ``start + bone`` (``d`` the unit
  bone direction; the overhang is behind the joint, as Transform2Act builds its capsules), with
  the body's radius; a bone shorter than :data:`~edison.tasks.robots.body.MIN_BONE_LENGTH` gives
  a sphere of the radius at the start. The 3D root is a sphere of ``spec.root_sphere_radius``.
* A camera ``track`` in the root body follows the robot (``trackcom``).
* Ground: a plane ``floor`` at z = 0 (``spec.floor``), or the Gap Crosser terrain: the height
  field ``terrain`` (:class:`~edison.tasks.robots.specs.GapTerrain`, its elevation written into
  the model) placed as geoms ``terrain{k}``, one per ``terrain.copies_x``, as Transform2Act does.
"""

from __future__ import annotations

import math
from functools import lru_cache

import mujoco
import numpy as np

from edison.tasks.robots.body import (
    GEAR,
    MIN_BONE_LENGTH,
    RADIUS,
    EXT_START,
    Robot,
    attribute_values,
    bone_vectors,
    hinge_axes,
)
from edison.tasks.robots.kinematics import kinematics
from edison.tasks.robots.specs import GapTerrain, RobotSpec

__all__ = ["build_model", "compile_mjcf", "number"]


def number(x: float) -> str:
    """A number as the model files write it: ``"0"`` for zero (of either sign), else 12
    significant digits (``%.12g``)."""
    v = float(x)
    if v == 0.0:
        return "0"
    return f"{v:.12g}"


def _v(xs) -> str:
    return " ".join(number(x) for x in xs)


def _camera(spec: RobotSpec) -> str:
    pos, xyaxes = kinematics(spec).track_camera
    return f'<camera name="track" mode="trackcom" pos="{pos}" xyaxes="{xyaxes}"/>'


def _root_joints(spec: RobotSpec) -> list[str]:
    arm = f'armature="{number(spec.root_joint_armature)}" damping="{number(spec.root_joint_damping)}" limited="false"'
    out = []
    for j in kinematics(spec).root_joints:
        if j.kind == "free":
            out.append(f'<freejoint name="{j.name}"/>')
            continue
        ref = "" if j.ref_axis is None else f' ref="{number(spec.root_pos[j.ref_axis])}"'
        out.append(f'<joint name="{j.name}" type="{j.kind}" axis="{j.axis}" pos="0 0 0"{ref} {arm}/>')
    return out


def _geom(i: int, bone: np.ndarray, radius: float, ext: float, friction: float) -> str:
    length = float(np.linalg.norm(bone))
    fr = f'friction="{number(friction)} 0.005 0.0001"'
    if length < MIN_BONE_LENGTH:
        return f'<geom name="g{i}" type="sphere" pos="0 0 0" size="{number(radius)}" {fr}/>'
    start = -ext * bone / length
    return f'<geom name="g{i}" type="capsule" fromto="{_v(start)} {_v(bone)}" size="{number(radius)}" {fr}/>'


@lru_cache(maxsize=8)
def _terrain_asset(terrain: GapTerrain) -> str:
    prof = terrain.profile()
    elevation = " ".join(f"{v:.6g}" for v in np.tile(prof, terrain.nrow))
    return (
        f'<hfield name="terrain" nrow="{terrain.nrow}" ncol="{terrain.ncol}" '
        f'size="{_v((terrain.half_x, terrain.half_y, terrain.relief, terrain.base))}" elevation="{elevation}"/>'
    )


def _terrain_geoms(terrain: GapTerrain) -> list[str]:
    return [
        f'<geom name="terrain{k}" type="hfield" hfield="terrain" pos="{number(x)} 0 {number(terrain.z)}" '
        f'condim="3" contype="1" conaffinity="1" material="ground"/>'
        for k, x in enumerate(terrain.copies_x)
    ]


def compile_mjcf(robot: Robot, spec: RobotSpec, terrain: GapTerrain | None = None) -> str:
    """The MJCF text of ``robot`` under ``spec`` (which must be the robot's task).

    ``terrain`` overrides ``spec.terrain`` (only meaningful for terrain tasks).
    """
    if spec.name != robot.spec_name:
        raise ValueError(f"robot is for task {robot.spec_name!r} but spec is {spec.name!r}")
    terrain = spec.terrain if terrain is None else terrain
    vals = attribute_values(robot, spec)
    bones = bone_vectors(robot, spec)
    axes = hinge_axes(robot, spec)
    kids = robot.children
    jr = math.radians(spec.joint_range_deg)

    if not spec.contacts:
        contact = 'contype="0" conaffinity="0"'
    elif spec.self_collision:
        contact = 'contype="1" conaffinity="1"'
    else:
        contact = 'contype="1" conaffinity="0"'  # robot geoms touch only the ground
    geom_default = (
        f'<geom condim="{spec.geom_condim}" {contact} density="{number(spec.geom_density)}" '
        f'margin="{number(spec.geom_margin)}" rgba="0.98 0.54 0.56 1"'
        + (f' solimp="{_v(spec.geom_solimp)}"' if spec.geom_solimp is not None else "")
        + (f' solref="{_v(spec.geom_solref)}"' if spec.geom_solref is not None else "")
        + "/>"
    )
    option = f'<option timestep="{number(spec.timestep)}" integrator="{spec.integrator}"'
    if spec.fluid_density or spec.fluid_viscosity:
        option += f' density="{number(spec.fluid_density)}" viscosity="{number(spec.fluid_viscosity)}"'
    option += "/>"

    lines = [
        f'<mujoco model="{robot.spec_name}">',
        # usethread="false": the threaded compiler starts a thread pool for every model with two
        # or more textures; a compile took 4.0 ms with it, 0.4-0.6 ms without (MuJoCo 4.0.1, one
        # core); the model is the same, byte for byte.
        '<compiler angle="radian" inertiafromgeom="true" autolimits="true" usethread="false"/>',
        option,
        "<default>",
        f'<joint armature="{number(spec.joint_armature)}" damping="{number(spec.joint_damping)}"/>',
        geom_default,
        '<motor ctrllimited="true" ctrlrange="-1 1"/>',
        "</default>",
        "<visual>",
        '<headlight ambient="0.3 0.3 0.3" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>',
        '<map znear="0.01"/>',
        "</visual>",
        "<asset>",
        '<texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.5 0.6" rgb2="0 0 0" '
        'width="16" height="16"/>',
        '<texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.3 0.2" rgb2="0.2 0.4 0.3" '
        'width="32" height="32"/>',
        '<material name="ground" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.2"/>',
        *([_terrain_asset(terrain)] if terrain is not None else []),
        "</asset>",
        "<worldbody>",
        '<light name="sun" directional="true" pos="0 0 5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>',
    ]
    if spec.floor:
        lines.append(
            f'<geom name="floor" type="plane" pos="0 0 0" size="0 0 0.05" condim="{spec.floor_condim}" '
            f'contype="1" conaffinity="1" material="ground"/>'
        )
    elif not spec.contacts and terrain is None:
        # A backdrop for pictures only (no contacts), below the largest capsule radius.
        lines.append(
            '<geom name="floor" type="plane" pos="0 0 -0.3" size="0 0 0.05" contype="0" conaffinity="0" '
            'material="ground"/>'
        )
    if terrain is not None:
        lines.extend(_terrain_geoms(terrain))

    def emit(i: int) -> None:
        if i == 0:
            lines.append(f'<body name="b0" pos="{_v(spec.root_pos)}">')
            lines.append(_camera(spec))
            lines.extend(_root_joints(spec))
            if spec.root_sphere_radius is not None:
                lines.append(
                    f'<geom name="g0" type="sphere" pos="0 0 0" size="{number(spec.root_sphere_radius)}" '
                    f'friction="{number(spec.root_friction)} 0.005 0.0001"/>'
                )
            else:
                lines.append(_geom(0, bones[0], vals[0, RADIUS], vals[0, EXT_START], spec.root_friction))
        else:
            parent = robot.bodies[i].parent
            lines.append(f'<body name="b{i}" pos="{_v(bones[parent])}">')
            lines.append(
                f'<joint name="j{i}" type="hinge" pos="0 0 0" axis="{_v(axes[i])}" '
                f'limited="true" range="{number(-jr)} {number(jr)}"/>'
            )
            lines.append(_geom(i, bones[i], vals[i, RADIUS], vals[i, EXT_START], spec.limb_friction))
        for c in kids[i]:
            emit(c)
        lines.append("</body>")

    emit(0)
    lines.append("</worldbody>")
    lines.append("<actuator>")
    for i in range(1, robot.n_bodies):
        lines.append(f'<motor name="m{i}" joint="j{i}" gear="{number(vals[i, GEAR])}"/>')
    lines.append("</actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def build_model(robot: Robot, spec: RobotSpec, terrain: GapTerrain | None = None) -> mujoco.MjModel:
    """``mujoco.MjModel`` of :func:`compile_mjcf` (MuJoCo errors propagate as ``ValueError``)."""
    return mujoco.MjModel.from_xml_string(compile_mjcf(robot, spec, terrain))
