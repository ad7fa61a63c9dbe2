"""Pictures of the robot tasks: MuJoCo's offscreen renderer, and a line drawing where it cannot render.

Everything that draws a robot goes through this module:

* :meth:`RobotTask.render_design <edison.tasks.robots.task.RobotTask.render_design>`: the design at
  its start pose, ``RENDER_WIDTH x RENDER_HEIGHT``, from the free camera of
  :func:`~edison.tasks.robots.env.frame_view` (:func:`design_picture`);
* :meth:`RobotEnv.render <edison.tasks.robots.env.RobotEnv.render>`: a slot's robot as it is now,
  ``env.render_size`` (default the design pictures' size), from the free camera that
  :meth:`RobotEnv.frame_camera <edison.tasks.robots.env.RobotEnv.frame_camera>` points at it, framed
  once per episode and then following the robot (:func:`render_slot`; ``edison show``'s pictures
  and animation);
* :meth:`RobotDesignEnv.render <edison.gym.RobotDesignEnv.render>`: the model's ``track`` camera
  (the gym env's ``rgb_array``).

Each draws with a :class:`Camera`, a ``mujoco.Renderer`` for one model at a time.

Offscreen OpenGL
----------------
``mujoco.Renderer`` takes its GL context from the backend ``MUJOCO_GL`` named when ``mujoco`` was
first imported. Here the backend is chosen when the first picture is drawn: the one ``MUJOCO_GL``
names (``egl``, ``osmesa`` or ``glfw``), else EGL and then OSMesa, the first whose context works
(a 16 x 16 probe, once per process), and every ``Renderer`` is made with that backend's context,
whatever ``MUJOCO_GL`` said at import. ``MUJOCO_GL=off`` (or ``disable``, ``false``, ``0``) turns
MuJoCo pictures off.

A failure to render is recorded for the whole process (:func:`broken`) and never retried: once
MuJoCo failed to make a render context, a second attempt can abort the process. Every later
picture raises :class:`MujocoUnavailable` with the first failure's message at once (the design
pictures of ``render="auto"`` fall back to :func:`draw_robot`).
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import sys
import warnings
import weakref
from typing import Any, Iterator

import mujoco
import numpy as np

from edison.core.task import RenderError, RenderUnavailable
from edison.tasks.robots import body as rb
from edison.tasks.robots.env import frame_view, robot_model_xml, start_pose
from edison.tasks.robots.kinematics import kinematics
from edison.tasks.robots.specs import RobotSpec

__all__ = [
    "RENDER_HEIGHT",
    "RENDER_WIDTH",
    "Camera",
    "MujocoUnavailable",
    "broken",
    "design_picture",
    "draw_robot",
    "render_slot",
]

RENDER_HEIGHT, RENDER_WIDTH = 240, 320
_GL_OFF = ("disable", "disabled", "off", "false", "0")
_GL_BACKENDS = ("egl", "osmesa", "glfw")


class MujocoUnavailable(RenderUnavailable):
    """MuJoCo cannot render offscreen in this process; the message says what each GL backend answered."""


# -- the process's GL backend and its record of a failure -----------------------------------------------
_gl: dict[str, Any] = {"cls": None, "name": "", "error": ""}  # the backend that worked; the first failure


def broken() -> str:
    """Why MuJoCo rendering failed in this process (``""`` while it has not)."""
    return _gl["error"]


def _fail(why: str) -> MujocoUnavailable:
    """Records a rendering failure for the whole process (the first one stays); returns the error to raise."""
    if not _gl["error"]:
        _gl["error"] = why
    return MujocoUnavailable(why)


def _backend() -> tuple[Any, str]:
    """The GL context class of the first working backend and its name; the probe runs once per
    process (a failure is recorded)."""
    if _gl["error"]:
        raise MujocoUnavailable(_gl["error"])
    if _gl["cls"] is not None:
        return _gl["cls"], _gl["name"]
    wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
    if wanted in _GL_OFF:
        raise _fail(f"MuJoCo rendering is turned off (MUJOCO_GL={wanted})")
    order = [wanted] if wanted in _GL_BACKENDS else []
    order += [b for b in ("egl", "osmesa") if b not in order]
    errors = []
    for name in order:
        try:
            cls = importlib.import_module(f"mujoco.{name}").GLContext
            probe = cls(16, 16)
            probe.make_current()
            probe.free()
        except Exception as err:  # any failure of a backend means: try the next one
            errors.append(f"{name}: {type(err).__name__}: {err}")
            continue
        _gl.update(cls=cls, name=name)
        return cls, name
    raise _fail(
        "no OpenGL backend for MuJoCo's offscreen rendering (" + "; ".join(errors) + "); "
        "install EGL (libegl1) or OSMesa (libosmesa6) and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
    )


@contextlib.contextmanager
def _renderer_context(cls: Any) -> Iterator[None]:
    """``mujoco.Renderer`` made inside this block gets a GL context of class ``cls``: it reads the
    class off its module's ``gl_context`` when it is made (and keeps the context it made)."""
    gl_context = getattr(sys.modules.get(getattr(mujoco.Renderer, "__module__", "")), "gl_context", None)
    if gl_context is None:  # another renderer: it keeps its own backend
        yield
        return
    missing = object()
    old = getattr(gl_context, "GLContext", missing)
    gl_context.GLContext = cls
    try:
        yield
    finally:
        if old is missing:
            del gl_context.GLContext
        else:
            gl_context.GLContext = old


class Camera:
    """Offscreen pictures, ``width x height``, through a ``mujoco.Renderer`` for one model at a time
    (a picture of another model replaces it). ``backend`` names the GL backend once one drew."""

    def __init__(self, width: int, height: int):
        for label, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"picture {label} must be an integer >= 1; got {v!r}")
        self.width, self.height = int(width), int(height)
        self.backend = ""
        self._model: Any = None
        self._renderer: Any = None

    def _renderer_for(self, model: mujoco.MjModel) -> Any:
        if self._renderer is not None and self._model is model:
            return self._renderer
        self.close()
        cls, self.backend = _backend()
        vis = model.vis.global_
        vis.offwidth = max(int(vis.offwidth), self.width)  # the offscreen buffer must hold the picture
        vis.offheight = max(int(vis.offheight), self.height)
        try:
            with _renderer_context(cls), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as err:
            raise _fail(f"MuJoCo's renderer failed ({self.backend}): {type(err).__name__}: {err}") from None
        self._model = model
        return self._renderer

    def render(self, model: mujoco.MjModel, data: mujoco.MjData, camera: Any = None) -> np.ndarray:
        """``uint8 [height, width, 3]`` of ``data``'s current state from ``camera`` (an
        ``MjvCamera``, a camera name of the model, or ``None``: MuJoCo's default free camera);
        raises :class:`MujocoUnavailable` where MuJoCo cannot render."""
        renderer = self._renderer_for(model)
        try:
            renderer.update_scene(data, camera=-1 if camera is None else camera)
            rgb = renderer.render()
        except Exception as err:
            raise _fail(f"MuJoCo rendering failed ({self.backend}): {type(err).__name__}: {err}") from None
        return np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8)[:, :, :3])

    def close(self) -> None:
        """Frees the renderer (and its GL context); the camera can draw again afterwards."""
        renderer, self._renderer, self._model = self._renderer, None, None
        if renderer is not None:
            renderer.close()


def _free_camera(lookat: np.ndarray, distance: float, azimuth: float, elevation: float) -> mujoco.MjvCamera:
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = lookat
    camera.distance, camera.azimuth, camera.elevation = distance, azimuth, elevation
    return camera


# -- design pictures -------------------------------------------------------------------------------
def design_picture(robot: rb.Robot, spec: RobotSpec, mode: str = "auto") -> np.ndarray:
    """``uint8 [RENDER_HEIGHT, RENDER_WIDTH, 3]``: the design at its start pose
    (:func:`~edison.tasks.robots.env.start_pose` without reset noise) from the free camera of
    :func:`~edison.tasks.robots.env.frame_view`. ``mode``: ``"auto"`` (MuJoCo, else
    :func:`draw_robot`), ``"mujoco"`` (MuJoCo only; its errors propagate) or ``"lines"``."""
    if mode == "lines":
        return draw_robot(robot)
    if mode == "mujoco":
        return _mujoco_picture(robot, spec)
    if not broken():
        try:
            return _mujoco_picture(robot, spec)
        except Exception:  # no MuJoCo picture of this design (a GL failure is recorded): draw instead
            pass
    return draw_robot(robot)


def _mujoco_picture(robot: rb.Robot, spec: RobotSpec) -> np.ndarray:
    model = mujoco.MjModel.from_xml_string(robot_model_xml(robot, spec))
    data = mujoco.MjData(model)
    start_pose(model, data, spec)
    camera = Camera(RENDER_WIDTH, RENDER_HEIGHT)
    try:
        return camera.render(model, data, _free_camera(*frame_view(model, data, spec, RENDER_WIDTH / RENDER_HEIGHT)))
    finally:
        camera.close()


# -- frames of a control env ---------------------------------------------------------------------------
_env_cameras: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # RobotEnv -> its Camera


def render_slot(env: Any, slot: int) -> np.ndarray:
    """``uint8 [H, W, 3]`` of a :class:`~edison.tasks.robots.env.RobotEnv` slot's robot as it is
    now, ``(W, H) = env.render_size`` (default ``RENDER_WIDTH x RENDER_HEIGHT``), from the free
    camera of ``env.frame_camera``. Raises :class:`~edison.core.task.RenderError` for a design that
    did not build and :class:`MujocoUnavailable` where MuJoCo cannot render."""
    size = env.render_size or (RENDER_WIDTH, RENDER_HEIGHT)
    sim = env.slot_data(slot)
    if sim is None:
        raise RenderError(f"the design has no simulation to render ({env.slot_error(slot)})")
    camera = _env_cameras.get(env)
    if camera is None or (camera.width, camera.height) != tuple(size):
        if camera is not None:
            camera.close()
        camera = _env_cameras[env] = Camera(*size)
    free = mujoco.MjvCamera()
    env.frame_camera(slot, free, camera.width / camera.height)
    return camera.render(*sim, free)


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
    kin = kinematics(spec)
    p0, p1, radius, depth = _capsules(robot)
    joints = rb.body_starts(robot)
    ground = spec.ground_height
    if kin.vertical and spec.reset_raise_until_free:  # raised off the ground as at a reset
        low = float(np.minimum(p0[:, 2], p1[:, 2]).min() - radius.max(initial=0.0))
        step = spec.reset_raise_step
        lift = step * math.ceil((ground - low) / step - 1e-9) if low < ground else 0.0
        for p in (p0, p1, joints):
            p[:, 2] += lift
    axes = kin.offset_axes
    a0, a1 = p0[:, axes], p1[:, axes]
    pts = np.concatenate([a0, a1])
    r = np.concatenate([radius, radius])
    lo = (pts - r[:, None]).min(axis=0)
    hi = (pts + r[:, None]).max(axis=0)
    if kin.vertical:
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
    if kin.vertical:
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
