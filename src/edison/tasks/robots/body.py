"""Robot designs: a tree of capsule bodies, the design moves on it, and its JSON form.

Representation
--------------
A :class:`Robot` is a tuple of :class:`Body` in *canonical order* — depth-first preorder from the
root (body 0), each body's children in the order they were added — plus the name of its task
spec (:data:`~edison.tasks.robots.specs.SPECS`). Robots are immutable; every move returns a new
one. Constructing a :class:`Robot` checks every design rule and raises
:class:`~edison.core.task.DesignError` if one is broken.

Each body has a *bone*: a vector from the body's start (where its hinge sits) to its end (where
its children start). The root starts at ``spec.root_pos``; every other body starts at its
parent's bone end. Each body carries five design attributes, in the order of :data:`ATTR_NAMES`:

====  ==========  ===========================================================================
 0    offset a    bone component along x
 1    offset b    bone component along z (``"xz"`` tasks) or y (``"xy"`` and ``"3d"``)
 2    gear        motor gear of the body's hinge
 3    radius      capsule radius
 4    ext_start   capsule overhang: the capsule starts this far *before* the body's start,
                  backwards along the bone, and ends at the bone end
====  ==========  ===========================================================================

The bone is ``(a, 0, b)`` in ``"xz"`` tasks and ``(a, b, 0)`` otherwise: 3D bones stay in the
horizontal plane of the root (z component 0), as in the reference, whose 3D offsets are xy only.

Stored values
-------------
Every attribute is stored as ``u`` in ``[-1, 1]`` — the arcsin-domain coordinate of the sin
mapping — and the physical value is::

    value(u) = lo + (hi - lo) * (sin(pi/2 * u) + 1) / 2          (u = 0: the midpoint)
    u(value) = arcsin(2 * (value - lo) / (hi - lo) - 1) / (pi/2)

An attribute action ``a`` moves the unbounded accumulator ``x = u + a``; the new physical value
is ``value(x)`` (bounded, smooth, never clipped). What is stored is the equivalent
``u' = fold(x) = arcsin(sin(pi/2 * x)) / (pi/2)`` (a triangle wave, exact for ``|x| <= 1``), for
which ``value(u') == value(x)``. So the stored ``u`` is always in ``[-1, 1]``, is exactly what
the policy observes (:func:`attribute_obs`), and round-trips through JSON bit for bit. The
accumulator lives for one step only: the next step starts from ``u'`` (there is no hidden
state, as in the reference, which re-reads ``u`` from the physical value every step), so once
an action carries ``x`` past a bound the value turns back, and further positive actions lower it.

Some attributes do nothing and are *inert*: the root's gear (the root has no motor) and, in the
3D task, all five of the root's (a sphere of fixed radius whose bone has zero length). Inert
attributes are stored as 0, ignore attribute actions and are observed as 0.

Design moves
------------
* Skeleton (:func:`apply_skeleton`), one action per body: 0 no-op, 1 add a child, 2 remove.
  A body may add if ``1 <= depth <= 2`` and it has fewer than ``spec.max_children`` children
  (the root never adds); a body may be removed if it is a leaf at depth ``>= 2`` (the seed's
  depth-1 limbs stay). All bodies act at once on the robot as it was at the start of the step;
  bodies added in a step act from the next step on. A new child copies its parent's five
  attributes and its hinge axis, and starts at the parent's bone end. A forbidden action
  raises, or (the robot tasks' default, as in the reference) is a no-op.
* Attributes (:func:`apply_attributes`), five continuous values per body, as described above.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any, Hashable

import numpy as np

from edison.core.task import DesignError
from edison.tasks.robots.kinematics import kinematics
from edison.tasks.robots.specs import SPECS, RobotSpec, get_spec

__all__ = [
    "ADD",
    "ATTR_NAMES",
    "EXT_START",
    "GEAR",
    "MIN_BONE_LENGTH",
    "N_ATTRS",
    "NOOP",
    "OFFSET_A",
    "OFFSET_B",
    "RADIUS",
    "REMOVE",
    "SKELETON_ACTIONS",
    "STAGES",
    "Body",
    "Robot",
    "apply_attributes",
    "apply_skeleton",
    "attribute_bounds",
    "attribute_mask",
    "attribute_obs",
    "attribute_values",
    "body_slots",
    "body_starts",
    "bone_vectors",
    "canonical_key",
    "describe",
    "edges",
    "fold",
    "from_json",
    "from_unit",
    "hinge_axes",
    "max_bodies",
    "node_features_design",
    "seed_robot",
    "skeleton_mask",
    "structural_max_bodies",
    "to_json",
    "to_unit",
]

ATTR_NAMES = ("offset_a", "offset_b", "gear", "radius", "ext_start")
OFFSET_A, OFFSET_B, GEAR, RADIUS, EXT_START = range(5)
N_ATTRS = len(ATTR_NAMES)

NOOP, ADD, REMOVE = 0, 1, 2
SKELETON_ACTIONS = ("no-op", "add child", "remove")

#: The policy stages of a robot trajectory, in the order of the observations' stage one-hot
#: (the graph policy's contract: :mod:`edison.models.gnn` reads them from here).
STAGES = ("skeleton", "attribute", "control")

#: Bones shorter than this get a sphere of the body's radius instead of a capsule (MuJoCo
#: rejects capsules whose end points nearly coincide).
MIN_BONE_LENGTH = 1e-4

_HALF_PI = 0.5 * math.pi
_KEY_SCALE = 10_000  # the canonical key rounds the stored u to 1e-4


# -- the sin mapping ------------------------------------------------------------------------------
def from_unit(u: Any, lo: Any, hi: Any) -> Any:
    """Physical value of a normalised ``u`` (any real; periodic with period 4)."""
    return lo + (hi - lo) * (np.sin(_HALF_PI * np.asarray(u, dtype=np.float64)) + 1.0) / 2.0


def to_unit(value: Any, lo: Any, hi: Any) -> Any:
    """The ``u`` in ``[-1, 1]`` of a physical value in ``[lo, hi]`` (inverse of :func:`from_unit`)."""
    n = 2.0 * (np.asarray(value, dtype=np.float64) - lo) / (hi - lo) - 1.0
    return np.arcsin(np.clip(n, -1.0, 1.0)) / _HALF_PI


def fold(x: Any) -> np.ndarray:
    """``arcsin(sin(pi/2 * x)) / (pi/2)``: the ``u`` in ``[-1, 1]`` with the same value as ``x``.

    Computed as the exact triangle wave, and returns ``x`` itself where ``|x| <= 1``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.mod(x + 1.0, 4.0)
    tri = np.where(y <= 2.0, y - 1.0, 3.0 - y)
    return np.clip(np.where(np.abs(x) <= 1.0, x, tri), -1.0, 1.0)


def attribute_bounds(spec: RobotSpec | str) -> np.ndarray:
    """``float64 [5, 2]``: ``(lower, upper)`` of each attribute, in :data:`ATTR_NAMES` order."""
    s = get_spec(spec)
    return np.array(
        [s.offset_bounds, s.offset_bounds, s.gear_bounds, s.radius_bounds, s.ext_start_bounds],
        dtype=np.float64,
    )


def _root_active(spec: RobotSpec) -> tuple[bool, ...]:
    capsule = spec.root_sphere_radius is None
    return (spec.root_offset, spec.root_offset, False, capsule, capsule)


# -- the design ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Body:
    """One body: its parent's index (-1 for the root), its depth and its five stored ``u``."""

    parent: int
    depth: int
    attrs: tuple[float, float, float, float, float]

    @property
    def offset_u(self) -> tuple[float, float]:
        return (self.attrs[OFFSET_A], self.attrs[OFFSET_B])

    @property
    def gear_u(self) -> float:
        return self.attrs[GEAR]

    @property
    def radius_u(self) -> float:
        return self.attrs[RADIUS]

    @property
    def ext_start_u(self) -> float:
        return self.attrs[EXT_START]


@dataclass(frozen=True)
class Robot:
    """A robot design: bodies in canonical order and the name of its task spec."""

    spec_name: str
    bodies: tuple[Body, ...]

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def spec(self) -> RobotSpec:
        return SPECS[self.spec_name]

    @property
    def n_bodies(self) -> int:
        return len(self.bodies)

    def __len__(self) -> int:
        return len(self.bodies)

    @cached_property
    def children(self) -> tuple[tuple[int, ...], ...]:
        """Each body's children, in order."""
        kids: list[list[int]] = [[] for _ in self.bodies]
        for i, b in enumerate(self.bodies):
            if b.parent >= 0:
                kids[b.parent].append(i)
        return tuple(tuple(k) for k in kids)

    @cached_property
    def _u(self) -> np.ndarray:
        u = np.array([b.attrs for b in self.bodies], dtype=np.float64)
        u.setflags(write=False)
        return u


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _validate(robot: Robot) -> None:
    name = robot.spec_name
    if not isinstance(name, str) or name not in SPECS:
        raise DesignError(f"unknown robot spec {name!r}; choose one of: {', '.join(sorted(SPECS))}")
    spec = SPECS[name]
    bodies = robot.bodies
    if not isinstance(bodies, tuple) or len(bodies) == 0:
        raise DesignError("a robot needs a non-empty tuple of bodies (body 0 is the root)")
    root_active = _root_active(spec)
    n_kids = [0] * len(bodies)
    path: list[int] = []
    for i, b in enumerate(bodies):
        if not isinstance(b, Body):
            raise DesignError(f"body {i} is a {type(b).__name__}, not a Body")
        if not _is_int(b.parent) or not _is_int(b.depth):
            raise DesignError(f"body {i}: parent and depth must be integers, got {b.parent!r}, {b.depth!r}")
        if i == 0:
            if b.parent != -1 or b.depth != 0:
                raise DesignError(
                    f"body 0 is the root: parent must be -1 and depth 0, got parent {b.parent} and depth {b.depth}"
                )
            path = [0]
        else:
            if not 0 <= b.parent < i:
                raise DesignError(
                    f"body {i}: parent {b.parent} must be an earlier body (0..{i - 1}); parents come before children"
                )
            want = bodies[b.parent].depth + 1
            if b.depth != want:
                raise DesignError(
                    f"body {i}: depth {b.depth} but its parent {b.parent} has depth {want - 1} (so it must be {want})"
                )
            if b.depth > spec.new_body_max_depth:
                raise DesignError(
                    f"body {i}: depth {b.depth} exceeds the maximum body depth {spec.new_body_max_depth}"
                )
            while path and path[-1] != b.parent:
                path.pop()
            if not path:
                raise DesignError(
                    f"body {i}: bodies are not in canonical order (depth-first from the root, each "
                    f"subtree contiguous): its parent {b.parent} is not on the path from the root to body {i - 1}"
                )
            path.append(i)
            n_kids[b.parent] += 1
        if not isinstance(b.attrs, tuple) or len(b.attrs) != N_ATTRS:
            raise DesignError(f"body {i}: attrs must be a tuple of {N_ATTRS} numbers ({', '.join(ATTR_NAMES)})")
        for k, u in enumerate(b.attrs):
            if not _is_number(u):
                raise DesignError(f"body {i}: attribute {ATTR_NAMES[k]!r} = {u!r} is not a number")
            if not math.isfinite(u):
                raise DesignError(f"body {i}: attribute {ATTR_NAMES[k]!r} = {u!r} is not finite")
            if not -1.0 <= u <= 1.0:
                raise DesignError(
                    f"body {i}: attribute {ATTR_NAMES[k]!r} = {u!r} is outside the normalised range [-1, 1]"
                )
            if i == 0 and not root_active[k] and u != 0.0:
                raise DesignError(
                    f"body 0: attribute {ATTR_NAMES[k]!r} is inert for the {name} root and must be 0, got {u!r}"
                )
    if n_kids[0] != spec.n_root_children:
        raise DesignError(
            f"the root has {n_kids[0]} children; {name} robots keep the seed's {spec.n_root_children} "
            f"(the root never adds and depth-1 bodies are never removed)"
        )
    for i in range(1, len(bodies)):
        if n_kids[i] > spec.max_children:
            raise DesignError(f"body {i} has {n_kids[i]} children; at most {spec.max_children} allowed")


def seed_robot(spec: RobotSpec | str) -> Robot:
    """The task's seed (initial) design, from ``spec.seed``."""
    s = get_spec(spec)
    bounds = attribute_bounds(s)
    depths: list[int] = []
    bodies = []
    for i, sb in enumerate(s.seed):
        depth = 0 if sb.parent < 0 else depths[sb.parent] + 1
        depths.append(depth)
        phys = (
            None if sb.offset is None else sb.offset[0],
            None if sb.offset is None else sb.offset[1],
            sb.gear,
            sb.radius,
            sb.ext_start,
        )
        active = _root_active(s) if i == 0 else (True,) * N_ATTRS
        u = tuple(
            float(to_unit(v, bounds[k, 0], bounds[k, 1])) if active[k] and v is not None else 0.0
            for k, v in enumerate(phys)
        )
        bodies.append(Body(parent=sb.parent, depth=depth, attrs=u))
    return Robot(spec_name=s.name, bodies=tuple(bodies))


# -- skeleton moves ---------------------------------------------------------------------------------
def _can_add(spec: RobotSpec, depth: int, n_children: int) -> bool:
    return spec.add_min_depth <= depth <= spec.add_max_depth and n_children < spec.max_children


def _can_remove(spec: RobotSpec, depth: int, n_children: int) -> bool:
    return depth >= spec.remove_min_depth and n_children == 0


def skeleton_mask(robot: Robot) -> np.ndarray:
    """``bool [n_bodies, 3]``: which of no-op / add child / remove each body may take."""
    spec = robot.spec
    mask = np.zeros((robot.n_bodies, 3), dtype=bool)
    mask[:, NOOP] = True
    for i, b in enumerate(robot.bodies):
        c = len(robot.children[i])
        mask[i, ADD] = _can_add(spec, b.depth, c)
        mask[i, REMOVE] = _can_remove(spec, b.depth, c)
    return mask


def _why_not(robot: Robot, i: int, action: int) -> str:
    spec = robot.spec
    d, c = robot.bodies[i].depth, len(robot.children[i])
    if action == ADD:
        if i == 0:
            return "the root never adds"
        if not spec.add_min_depth <= d <= spec.add_max_depth:
            return f"its depth {d} is outside {spec.add_min_depth}..{spec.add_max_depth}"
        return f"it already has {c} children (at most {spec.max_children})"
    if d < spec.remove_min_depth:
        return f"its depth {d} is below {spec.remove_min_depth} (the root and the seed's depth-1 limbs stay)"
    return f"it is not a leaf ({c} children)"


FORBIDDEN_SKELETON = ("raise", "noop")


def apply_skeleton(robot: Robot, actions: Any, forbidden: str = "raise") -> Robot:
    """One skeleton step: ``actions[i]`` in {0, 1, 2} for body ``i``; returns the new robot.

    An action a body may not take (see :func:`skeleton_mask`) raises ``ValueError`` naming the
    body and the action (``forbidden="raise"``), or does nothing (``forbidden="noop"``, the
    reference's rule: its skeleton categorical is not masked and a forbidden choice is a no-op).
    """
    if forbidden not in FORBIDDEN_SKELETON:
        raise ValueError(f"forbidden must be one of {', '.join(FORBIDDEN_SKELETON)}; got {forbidden!r}")
    n = robot.n_bodies
    a = np.asarray(actions)
    if a.shape != (n,):
        raise ValueError(f"skeleton actions must have shape ({n},) for a {n}-body robot, got {a.shape}")
    acts: list[int] = []
    for i, x in enumerate(a.tolist()):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or x not in (NOOP, ADD, REMOVE):
            raise ValueError(f"body {i}: skeleton action {x!r} is not one of 0 (no-op), 1 (add child), 2 (remove)")
        acts.append(int(x))
    mask = skeleton_mask(robot)
    for i, x in enumerate(acts):
        if not mask[i, x]:
            if forbidden == "noop":
                acts[i] = NOOP
                continue
            raise ValueError(f"body {i}: action {x} ({SKELETON_ACTIONS[x]}) is not allowed: {_why_not(robot, i, x)}")
    if all(x == NOOP for x in acts):
        return robot

    attrs = [b.attrs for b in robot.bodies]
    kids = [list(c) for c in robot.children]
    for i, x in enumerate(acts):
        if x == ADD:
            kids.append([])
            kids[i].append(len(attrs))
            attrs.append(attrs[i])
    for i, x in enumerate(acts):
        if x == REMOVE:
            kids[robot.bodies[i].parent].remove(i)

    bodies: list[Body] = []
    stack = [(0, -1, 0)]  # (node, parent's new index, depth)
    while stack:
        node, parent, depth = stack.pop()
        idx = len(bodies)
        bodies.append(Body(parent=parent, depth=depth, attrs=attrs[node]))
        for c in reversed(kids[node]):
            stack.append((c, idx, depth + 1))
    return Robot(spec_name=robot.spec_name, bodies=tuple(bodies))


# -- attribute moves ------------------------------------------------------------------------------
def attribute_mask(robot: Robot) -> np.ndarray:
    """``bool [n_bodies, 5]``: which attributes do something (inert ones are ``False``)."""
    mask = np.ones((robot.n_bodies, N_ATTRS), dtype=bool)
    mask[0] = _root_active(robot.spec)
    return mask


def apply_attributes(robot: Robot, actions: Any) -> Robot:
    """One attribute step: ``u <- fold(u + action)`` for every active attribute.

    ``actions`` is ``[n_bodies, 5]`` in :data:`ATTR_NAMES` order; entries of inert attributes are
    ignored. Non-finite actions raise ``ValueError``.
    """
    n = robot.n_bodies
    a = np.asarray(actions, dtype=np.float64)
    if a.shape != (n, N_ATTRS):
        raise ValueError(f"attribute actions must have shape ({n}, {N_ATTRS}), got {a.shape}")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        i, k = (int(v) for v in bad[0])
        raise ValueError(f"body {i}: attribute action for {ATTR_NAMES[k]!r} is {a[i, k]!r}, not finite")
    mask = attribute_mask(robot)
    new = np.where(mask, fold(robot._u + a), robot._u)
    bodies = tuple(
        Body(parent=b.parent, depth=b.depth, attrs=tuple(row))  # type: ignore[arg-type]
        for b, row in zip(robot.bodies, new.tolist())  # tolist: Python floats in one call
    )
    return Robot(spec_name=robot.spec_name, bodies=bodies)


def attribute_obs(robot: Robot) -> np.ndarray:
    """``float32 [n_bodies, 5]``: the stored ``u`` in ``[-1, 1]`` (inert attributes are 0)."""
    return robot._u.astype(np.float32)


def attribute_values(robot: Robot, spec: RobotSpec | None = None) -> np.ndarray:
    """``float64 [n_bodies, 5]``: physical attribute values; ``NaN`` where inert."""
    s = robot.spec if spec is None else spec
    b = attribute_bounds(s)
    vals = from_unit(robot._u, b[:, 0], b[:, 1])
    return np.where(attribute_mask(robot), vals, np.nan)


# -- geometry ---------------------------------------------------------------------------------------
def bone_vectors(robot: Robot, spec: RobotSpec | None = None) -> np.ndarray:
    """``float64 [n_bodies, 3]``: each body's bone (start to end) in world axes at ``qpos0``."""
    s = robot.spec if spec is None else spec
    vals = attribute_values(robot, s)
    bones = np.zeros((robot.n_bodies, 3), dtype=np.float64)
    first, second = kinematics(s).offset_axes
    bones[:, first] = vals[:, OFFSET_A]
    bones[:, second] = vals[:, OFFSET_B]
    return np.nan_to_num(bones, nan=0.0)  # an inert root offset is a zero-length bone


def body_starts(robot: Robot, spec: RobotSpec | None = None) -> np.ndarray:
    """``float64 [n_bodies, 3]``: world position of each body's start at ``qpos0``."""
    s = robot.spec if spec is None else spec
    bones = bone_vectors(robot, s)
    starts = np.zeros_like(bones)
    starts[0] = s.root_pos
    for i in range(1, robot.n_bodies):
        p = robot.bodies[i].parent
        starts[i] = starts[p] + bones[p]
    return starts


@lru_cache(maxsize=None)
def _seed_axes(spec: RobotSpec) -> np.ndarray:
    """``float64 [n_root_children, 3]``: the unit hinge axes of the seed's limbs, in order."""
    if any(b.parent > 0 for b in spec.seed):
        raise NotImplementedError("hinge axes are derived for seeds whose limbs all hang from the root")
    axes = np.array([b.axis for b in spec.seed if b.parent == 0], dtype=np.float64).reshape(-1, 3)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    axes.setflags(write=False)
    return axes


def hinge_axes(robot: Robot, spec: RobotSpec | None = None) -> np.ndarray:
    """``float64 [n_bodies, 3]``: the unit hinge axis of each non-root body (row 0 is zero).

    As in the reference, where a new body is a copy of its parent's and the axis is never
    recomputed: every body has the axis of the seed limb it grew from (its depth-1 ancestor,
    the root's ``k``-th child being the seed's ``k``-th limb), whatever the bones became.
    ``"xz"``: -y; ``"xy"``: z; ``"3d"``: the seed leg's diagonal axis. Derived from the tree, so
    the axis is no design state of its own.
    """
    s = robot.spec if spec is None else spec
    seed = _seed_axes(s)
    axes = np.zeros((robot.n_bodies, 3), dtype=np.float64)
    limb = [-1] * robot.n_bodies
    root_kids = robot.children[0]
    for i in range(1, robot.n_bodies):
        p = robot.bodies[i].parent
        limb[i] = root_kids.index(i) if p == 0 else limb[p]
        axes[i] = seed[limb[i]]
    return axes


# -- observations and identity ----------------------------------------------------------------------------
def node_features_design(robot: Robot) -> np.ndarray:
    """``float32 [n_bodies, max_depth + 5]``: depth one-hot (size 4) then the 5 stored ``u``."""
    d = robot.spec.max_depth
    onehot = np.zeros((robot.n_bodies, d), dtype=np.float32)
    onehot[np.arange(robot.n_bodies), [b.depth for b in robot.bodies]] = 1.0
    return np.concatenate([onehot, attribute_obs(robot)], axis=1)


def edges(robot: Robot) -> np.ndarray:
    """``int64 [2, 2 * (n_bodies - 1)]``: child->parent and parent->child for every body."""
    pairs = []
    for i, b in enumerate(robot.bodies[1:], start=1):
        pairs.append((i, b.parent))
        pairs.append((b.parent, i))
    if not pairs:
        return np.zeros((2, 0), dtype=np.int64)
    return np.array(pairs, dtype=np.int64).T.copy()


@lru_cache(maxsize=None)
def _slot_table(spec: RobotSpec) -> dict[tuple[int, ...], int]:
    table: dict[tuple[int, ...], int] = {(): 0}
    frontier = [(k,) for k in range(spec.n_root_children)]
    depth = 1
    while frontier:
        nxt = []
        for path in frontier:
            table[path] = len(table)
            if _can_add(spec, depth, 0):
                nxt.extend(path + (k,) for k in range(spec.max_children))
        frontier, depth = nxt, depth + 1
    return table


def structural_max_bodies(spec: RobotSpec | str) -> int:
    """The most bodies any valid robot of this task can have (full tree under the rules).

    14 for the planar tasks, 29 for 3D. A design refined again after being taken from the
    design buffer can go beyond :func:`max_bodies` (13 in the planar tasks), never beyond this.
    """
    return len(_slot_table(get_spec(spec)))


def body_slots(robot: Robot) -> np.ndarray:
    """``int64 [n_bodies]``: each body's fixed position in the full tree of the task.

    The path from the root (child positions) is numbered breadth-first over every path the
    rules allow, so slots lie in ``[0, structural_max_bodies)``, body 0 has slot 0, and a body
    keeps its slot while the bodies around it change (a stable identity for per-body weights).
    """
    table = _slot_table(robot.spec)
    paths: list[tuple[int, ...]] = [()]
    for i, b in enumerate(robot.bodies[1:], start=1):
        pos = robot.children[b.parent].index(i)
        paths.append(paths[b.parent] + (pos,))
    return np.array([table[p] for p in paths], dtype=np.int64)


def canonical_key(robot: Robot) -> Hashable:
    """A hashable key: the task, the tree and the stored ``u`` rounded to 1e-4.

    Siblings are sorted inside the key, so robots that differ only in the order of siblings (the
    same physical robot) share a key.
    """
    kids = robot.children

    def enc(i: int) -> tuple:
        q = tuple(int(round(u * _KEY_SCALE)) for u in robot.bodies[i].attrs)
        return (q, tuple(sorted(enc(c) for c in kids[i])))

    return (robot.spec_name, enc(0))


def max_bodies(spec: RobotSpec | str, steps: int | None = None) -> int:
    """Bodies reachable from the seed in ``steps`` skeleton steps (default ``spec.skeleton_steps``).

    Adding wherever allowed at every step reaches the most: 13 for the planar tasks and 29 for
    3D in 5 steps.
    """
    s = get_spec(spec)
    return _max_bodies(s.name, s.skeleton_steps if steps is None else int(steps))


@lru_cache(maxsize=None)
def _max_bodies(name: str, steps: int) -> int:
    robot = seed_robot(name)
    for _ in range(steps):
        robot = apply_skeleton(robot, skeleton_mask(robot)[:, ADD].astype(np.int64))
    return robot.n_bodies


# -- files -------------------------------------------------------------------------------------------------
def to_json(robot: Robot) -> dict:
    """``{"spec": name, "bodies": [{"parent", "depth", "u": [5 floats]}, ...]}`` (JSON-able)."""
    return {
        "spec": robot.spec_name,
        "bodies": [
            {"parent": int(b.parent), "depth": int(b.depth), "u": [float(u) for u in b.attrs]}
            for b in robot.bodies
        ],
    }


_JSON_KEYS = ("spec", "bodies")
_BODY_KEYS = ("parent", "depth", "u")


def from_json(data: Any, spec: RobotSpec | str | None = None) -> Robot:
    """Inverse of :func:`to_json` (also takes the JSON text); raises :class:`DesignError`.

    With ``spec``, the design must be for that task.
    """
    if isinstance(data, (str, bytes)):
        try:
            data = json.loads(data)
        except ValueError as err:
            raise DesignError(f"not valid JSON: {err}") from err
    if not isinstance(data, dict):
        raise DesignError(f"a robot design is a JSON object with keys 'spec' and 'bodies', got {type(data).__name__}")
    missing = [k for k in _JSON_KEYS if k not in data]
    if missing:
        raise DesignError(f"robot design is missing {', '.join(repr(k) for k in missing)}")
    extra = sorted(str(k) for k in data if k not in _JSON_KEYS)
    if extra:
        raise DesignError(f"robot design has unknown keys {', '.join(repr(k) for k in extra)}")
    name = data["spec"]
    if not isinstance(name, str) or name not in SPECS:
        raise DesignError(f"unknown robot spec {name!r}; choose one of: {', '.join(sorted(SPECS))}")
    if spec is not None:
        want = spec.name if isinstance(spec, RobotSpec) else str(spec)
        if name != want:
            raise DesignError(f"the design is for task {name!r}, not {want!r}")
    raw = data["bodies"]
    if not isinstance(raw, list) or not raw:
        raise DesignError("'bodies' must be a non-empty list (body 0 is the root)")
    bodies = []
    for i, rb in enumerate(raw):
        if not isinstance(rb, dict):
            raise DesignError(f"body {i} must be an object with keys {', '.join(_BODY_KEYS)}")
        if set(rb) != set(_BODY_KEYS):
            raise DesignError(
                f"body {i} must have exactly the keys {', '.join(_BODY_KEYS)}, got {', '.join(sorted(map(str, rb)))}"
            )
        if not _is_int(rb["parent"]) or not _is_int(rb["depth"]):
            raise DesignError(f"body {i}: parent and depth must be integers, got {rb['parent']!r}, {rb['depth']!r}")
        u = rb["u"]
        if not isinstance(u, list) or len(u) != N_ATTRS:
            raise DesignError(f"body {i}: 'u' must be a list of {N_ATTRS} numbers ({', '.join(ATTR_NAMES)})")
        for k, x in enumerate(u):
            if not _is_number(x):
                raise DesignError(f"body {i}: attribute {ATTR_NAMES[k]!r} = {x!r} is not a number")
            try:
                float(x)
            except OverflowError:
                raise DesignError(f"body {i}: attribute {ATTR_NAMES[k]!r} is an integer of {len(str(x))} digits, "
                                  "too large for a number") from None
        attrs = tuple(float(x) for x in u)
        bodies.append(Body(parent=int(rb["parent"]), depth=int(rb["depth"]), attrs=attrs))  # type: ignore[arg-type]
    return Robot(spec_name=name, bodies=tuple(bodies))


def describe(robot: Robot) -> str:
    """A short human-readable summary with the physical attribute values."""
    vals = attribute_values(robot)
    lines = [f"{robot.spec_name}: {robot.n_bodies} bodies"]
    for i, b in enumerate(robot.bodies):
        parts = [f"{name}={v:.4g}" for name, v in zip(ATTR_NAMES, vals[i]) if not np.isnan(v)]
        lines.append(f"  b{i} (parent {b.parent}, depth {b.depth}): {' '.join(parts)}")
    return "\n".join(lines)
