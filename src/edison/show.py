"""Pictures and animations of the best designs of a training run.

``show_run(DIR)`` rebuilds a run from its folder and newest checkpoint
(:meth:`~edison.core.trainer.Trainer.resume`) and writes into ``DIR/show/`` (or ``out_dir``):

``design_{k}.png``  the ``k``-th best design, ``k = 1..top``;
``best.gif``        the trained control policy operating the best design with mode actions
                    (deterministic), one frame per control step, for at most ``frames`` steps;
``best.mp4``        the same frames, only when ``imageio-ffmpeg`` is installed.

Each file is written whole and then moved into place, so a reader never sees half a picture.
The folder keeps a list of what ``show_run`` wrote, ``.edison-show.json`` (names and SHA-256
hashes): of an earlier call's outputs, those the new call does not write again are removed at its
end, if they are still as written; no other file is ever deleted, whatever its name (``out_dir``
may be any folder). ``show_run`` returns what it wrote and why anything was skipped (see
:func:`show_run`).

Ranking
-------
By default the buffer's ``top`` highest-valued designs are re-evaluated with the checkpoint's
policy exactly as the trainer's evaluation does (the run's own evaluation seeds and number of
episodes, the headline suite; :meth:`~edison.core.evaluate.Evaluator.top`) and ranked by their
mean return. That ranking belongs to the checkpoint's policy even where the checkpoint was
written between evaluations, and ``top`` may exceed the run's ``top_k``. ``rerank=False`` uses
the ranking stored in the checkpoint instead (the designs of ``designs/best_*.json``), which costs
no episodes.

Episode
-------
The best design runs one episode of the task's control env (``suite``, default the headline
evaluation suite) reset with ``episode_seed``, with the same calls as
:func:`~edison.core.rollout.run_episodes`, so its return is the one ``run_episodes`` gives for
that design and seed. The episode always runs to its end; frames are drawn for its first
``frames`` steps, so the animation holds ``min(frames, episode_steps)`` frames.

Pictures and frames
-------------------
Frames come from the first of these the control env offers:

1. ``env.render_frame(slot) -> uint8 [H, W, 3]``: a task's own frame renderer;
2. ``env.slot_data(slot) -> (mujoco.MjModel, mujoco.MjData)`` (the robot tasks): an offscreen
   MuJoCo render of slot 0 after each step, ``size`` pixels, from a free camera the env points
   with ``env.frame_camera(slot, camera, aspect)`` where it has that method (the robot tasks
   frame the robot and its ground, and follow the robot), else from the model's camera ``track``
   or MuJoCo's default free camera where there is none;
3. ``env.board``, bool ``[num_envs, H, W]`` with row 0 at the bottom (Tetris): the board drawn
   under the task's picture of the design, the piece placed by the step in its block's colour;
4. ``env.built`` and ``env.target``, bool ``[num_envs, S * S]`` with ``env.size = S`` (pattern):
   the grid under the task's picture of the design, target cells already built green, target
   cells still missing pale, cells built outside the target red.

Otherwise no animation is written and ``skipped`` says so. Each frame carries the step and the
return so far, and a progress bar along its bottom edge; the bar also makes consecutive frames
differ (GIF writers merge identical neighbours into one longer frame) so that the GIF holds one
frame per step while ``frames`` does not exceed the frame width.

Design pictures: for MuJoCo envs a render (``size`` pixels, same camera) of the design at the
initial state of an episode reset with ``episode_seed``; for every other task, and where MuJoCo
cannot render, the task's :meth:`~edison.core.task.DesignTask.render_design` at its own size.

Offscreen OpenGL
----------------
MuJoCo renders through a GL context of the backend ``MUJOCO_GL`` names (``egl``, ``osmesa`` or
``glfw``); where it names none, EGL and then OSMesa are tried. Importing this module sets
``MUJOCO_GL=egl`` on Linux where it is unset and libEGL is installed (else ``osmesa`` where
libOSMesa is), so that MuJoCo's own ``Renderer`` (used by a robot task's ``render_design``) also
renders headless when this module is imported before ``mujoco``.
The context is created here rather than by ``mujoco.Renderer``, whose backend is fixed when
``mujoco`` is first imported. Without a working backend the pictures fall back to
``render_design``, the MuJoCo animation is skipped, and ``skipped`` says what each backend
answered. A failed render is recorded for the whole process, in the record the robot tasks'
pictures keep, and never retried: once MuJoCo failed to make a render context, a second attempt
can abort the process. So where a robot task's picture already failed in a process (``mujoco``
imported without a usable ``MUJOCO_GL``), run ``show_run`` in a fresh one.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable


def _default_gl_backend() -> None:
    """``MUJOCO_GL=egl`` (else ``osmesa``) on Linux where it is unset and the library is there:
    naming a backend whose library is missing would make ``import mujoco`` itself fail."""
    if not sys.platform.startswith("linux") or os.environ.get("MUJOCO_GL"):
        return
    import ctypes.util

    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            return


_default_gl_backend()

import numpy as np

__all__ = ["SHOW_DIR", "MujocoUnavailable", "show_run"]

SHOW_DIR = "show"
GIF_NAME = "best.gif"
MP4_NAME = "best.mp4"

_BAR_DONE = (40, 40, 40)
_BAR_TODO = (200, 200, 200)
_WHITE = (255, 255, 255)
_FRAME_MARGIN = 8
_CAPTION_PX = 22  # room above a drawn frame for its caption
_BLOCK_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))
_GL_OFF = ("disable", "disabled", "off", "false", "0")
_GL_BACKENDS = ("egl", "osmesa", "glfw")


class MujocoUnavailable(RuntimeError):
    """MuJoCo cannot render offscreen here; the message says what each GL backend answered."""


# -- offscreen MuJoCo rendering -----------------------------------------------------------------------
_gl_backend: dict[str, Any] = {"cls": None, "name": "", "error": ""}  # the first one that worked


def _shared_gl_record() -> dict[str, str]:
    """The process-wide record of a failed MuJoCo render, shared with the robot tasks' pictures:
    after one failed ``MjrContext`` a second attempt can abort the whole process, so nothing
    tries again once it is set."""
    from edison.tasks.robots.task import _gl_state

    return _gl_state


def _gl_broken(why: str) -> MujocoUnavailable:
    """Records a rendering failure for the whole process; returns the error to raise."""
    _gl_backend["error"] = why
    record = _shared_gl_record()
    if not record["broken"]:
        record["broken"] = why
    return MujocoUnavailable(why)


def _gl_context_class() -> tuple[Any, str]:
    """The GL context class of the first working backend and its name; the probe runs once per
    process (its result, good or bad, is kept)."""
    if _gl_backend["error"]:
        raise MujocoUnavailable(_gl_backend["error"])
    earlier = _shared_gl_record()["broken"]
    if earlier:
        _gl_backend["error"] = (
            f"MuJoCo rendering already failed in this process ({earlier}); run it again in a fresh process "
            f"with MUJOCO_GL=egl or MUJOCO_GL=osmesa set before Python starts"
        )
        raise MujocoUnavailable(_gl_backend["error"])
    if _gl_backend["cls"] is not None:
        return _gl_backend["cls"], _gl_backend["name"]
    wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
    if wanted in _GL_OFF:
        _gl_backend["error"] = f"MuJoCo rendering is turned off (MUJOCO_GL={wanted})"
        raise MujocoUnavailable(_gl_backend["error"])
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
        _gl_backend.update(cls=cls, name=name)
        return cls, name
    raise _gl_broken(
        "no OpenGL backend for MuJoCo's offscreen rendering (" + "; ".join(errors) + "); "
        "install EGL (libegl1) or OSMesa (libosmesa6) and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
    )


class _MujocoCamera:
    """Offscreen renders of MuJoCo models (one GL context, one ``MjrContext`` per model)."""

    def __init__(self, width: int, height: int):
        import mujoco

        self.mj = mujoco
        self.width, self.height = width, height
        cls, self.backend = _gl_context_class()
        try:
            self.gl = cls(width, height)
            self.gl.make_current()
        except Exception as err:
            raise _gl_broken(f"the {self.backend} GL context failed: {type(err).__name__}: {err}") from None
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.option = mujoco.MjvOption()
        self._models: dict[int, tuple[Any, Any, Any, Any]] = {}  # id(model): (model, scene, camera, MjrContext)
        self._free = mujoco.MjvCamera()

    def _prepare(self, model: Any) -> tuple[Any, Any, Any, Any]:
        hit = self._models.get(id(model))
        if hit is not None and hit[0] is model:
            return hit
        mj = self.mj
        vis = model.vis.global_
        vis.offwidth = max(int(vis.offwidth), self.width)  # the offscreen buffer must hold the frame
        vis.offheight = max(int(vis.offheight), self.height)
        scene = mj.MjvScene(model, maxgeom=2000)
        camera = mj.MjvCamera()
        cam_id = mj.mj_name2id(model, mj.mjtObj.mjOBJ_CAMERA, "track")
        if cam_id >= 0:
            camera.type = mj.mjtCamera.mjCAMERA_FIXED
            camera.fixedcamid = cam_id
        else:
            camera.type = mj.mjtCamera.mjCAMERA_FREE
            mj.mjv_defaultFreeCamera(model, camera)
        self.gl.make_current()
        try:
            con = mj.MjrContext(model, mj.mjtFontScale.mjFONTSCALE_100.value)
        except Exception as err:
            raise _gl_broken(f"MuJoCo's render context failed ({self.backend}): {type(err).__name__}: {err}") from None
        entry = (model, scene, camera, con)
        self._models[id(model)] = entry
        return entry

    def render(self, model: Any, data: Any, frame: Callable[[Any, float], None] | None = None) -> np.ndarray:
        """``uint8 [height, width, 3]`` of ``data``'s current state; ``frame(camera, aspect)``,
        where given, points a free camera instead of the model's own."""
        mj = self.mj
        model, scene, camera, con = self._prepare(model)
        if frame is not None:
            camera = self._free
            frame(camera, self.width / self.height)
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        try:
            self.gl.make_current()
            mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN.value, con)
            mj.mjv_updateScene(model, data, self.option, None, camera, mj.mjtCatBit.mjCAT_ALL.value, scene)
            mj.mjr_render(self.rect, scene, con)
            mj.mjr_readPixels(rgb, None, self.rect, con)
        except Exception as err:
            raise _gl_broken(f"MuJoCo rendering failed ({self.backend}): {type(err).__name__}: {err}") from None
        return np.ascontiguousarray(rgb[::-1])

    def close(self) -> None:
        if self.gl is None:
            return
        try:
            self.gl.make_current()
            for _, _, _, con in self._models.values():
                con.free()
        finally:
            self._models.clear()
            self.gl.free()
            self.gl = None


# -- drawings -------------------------------------------------------------------------------------------
def _as_rgb(img: Any) -> np.ndarray:
    """A picture as contiguous ``uint8 [H, W, 3]`` (grey and RGBA pictures accepted; float
    pictures are read as ``[0, 1]``)."""
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = np.clip(np.nan_to_num(a.astype(np.float64)) * (255.0 if a.dtype.kind == "f" else 1.0), 0, 255)
        a = np.rint(a).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"a picture must be [H, W, 3]; got shape {np.shape(img)}")
    return np.ascontiguousarray(a[:, :, :3])


def _grid(cells: np.ndarray, colours: np.ndarray, cell_px: int, line: tuple = (120, 120, 120)) -> np.ndarray:
    """``cells`` int ``[R, C]`` (indices into ``colours [K, 3]``) drawn as a grid with 1-px lines."""
    rows, cols = cells.shape
    step = cell_px + 1
    img = np.empty((rows * step + 1, cols * step + 1, 3), dtype=np.uint8)
    img[:] = line
    colours = np.asarray(colours, dtype=np.uint8)
    for r in range(rows):
        for c in range(cols):
            img[1 + r * step : (r + 1) * step, 1 + c * step : (c + 1) * step] = colours[cells[r, c]]
    return img


def _stack(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """``top`` above ``bottom``, both centred, on white with margins (room for the caption on top)."""
    m, c = _FRAME_MARGIN, _CAPTION_PX
    w = max(top.shape[1], bottom.shape[1]) + 2 * m
    h = c + top.shape[0] + bottom.shape[0] + 2 * m
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = _WHITE
    for y, part in ((c, top), (c + m + top.shape[0], bottom)):
        x = (w - part.shape[1]) // 2
        img[y : y + part.shape[0], x : x + part.shape[1]] = part
    return img


def _font(height: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(8, min(16, height // 16)))
    except TypeError:  # an older Pillow: the fixed bitmap font
        return ImageFont.load_default()


def _decorate(img: np.ndarray, i: int, n: int, step: int, ret: float, font: Any) -> np.ndarray:
    """Frame ``i`` of ``n`` with its caption (step, return so far) and the progress bar."""
    from PIL import Image, ImageDraw

    out = img.copy()
    h, w = out.shape[:2]
    bar = max(2, h // 60)
    done = int(round((i + 1) * w / n))
    out[h - bar :, :done] = _BAR_DONE
    out[h - bar :, done:] = _BAR_TODO
    pic = Image.fromarray(out)
    text = f"step {step}  return {ret:.4g}"
    draw = ImageDraw.Draw(pic)
    try:
        draw.text((3, 2), text, font=font, fill=_WHITE, stroke_width=1, stroke_fill=(0, 0, 0))
    except (TypeError, ValueError, OSError):  # a font without strokes
        draw.text((3, 2), text, font=font, fill=(0, 0, 0))
    return np.asarray(pic)


class _Frames:
    """Where an animation's frames come from: ``start`` after the reset, ``frame`` after each step."""

    kind = ""

    def start(self, env: Any) -> None:
        pass

    def frame(self, env: Any, info: dict) -> np.ndarray:
        raise NotImplementedError


class _EnvFrames(_Frames):
    kind = "env.render_frame"

    def frame(self, env, info):
        return _as_rgb(env.render_frame(0))


class _MujocoFrames(_Frames):
    def __init__(self, camera: _MujocoCamera):
        self.camera = camera
        self.kind = f"mujoco/{camera.backend}"

    def frame(self, env, info):
        sim = env.slot_data(0)
        if sim is None:
            why = env.slot_error(0) if hasattr(env, "slot_error") else "no simulation"
            raise MujocoUnavailable(f"the design has no simulation to render ({why})")
        return self.camera.render(*sim, frame=_framer(env, 0))


def _framer(env: Any, slot: int) -> Callable[[Any, float], None] | None:
    """``env.frame_camera`` bound to ``slot``, or ``None`` where the env has none."""
    f = getattr(env, "frame_camera", None)
    return (lambda camera, aspect: f(slot, camera, aspect)) if callable(f) else None


class _BoardFrames(_Frames):
    """Tetris-like boards: ``env.board [n, H, W]``, row 0 at the bottom."""

    kind = "board drawing"

    def __init__(self, design_picture: np.ndarray):
        self.design = design_picture
        self.before = None
        self.piece = None

    def _remember(self, env):
        self.before = np.array(env.board[0], dtype=bool)
        self.piece = int(env.current_piece([0])[0]) if hasattr(env, "current_piece") else None

    def start(self, env):
        self._remember(env)

    def frame(self, env, info):
        board = np.array(env.board[0], dtype=bool)
        cells = board.astype(np.int64)  # 0 empty, 1 placed earlier
        if self.piece is not None:
            cells[board & ~self.before] = 2 + self.piece % len(_BLOCK_COLOURS)
        colours = np.array([(236, 236, 236), (110, 120, 140), *_BLOCK_COLOURS], dtype=np.uint8)
        cell_px = max(6, min(20, 240 // max(board.shape)))
        picture = _grid(cells[::-1], colours, cell_px)  # row 0 at the bottom of the picture
        self._remember(env)
        return _stack(self.design, picture)


class _PatternFrames(_Frames):
    """Pattern-like grids: ``env.built`` and ``env.target`` ``[n, S * S]``, ``env.size = S``."""

    kind = "pattern drawing"

    def __init__(self, design_picture: np.ndarray):
        self.design = design_picture

    def frame(self, env, info):
        s = int(env.size)
        built = np.asarray(env.built[0], dtype=bool).reshape(s, s)
        target = np.asarray(env.target[0], dtype=bool).reshape(s, s)
        cells = np.zeros((s, s), dtype=np.int64)
        cells[target & ~built] = 1
        cells[target & built] = 2
        cells[built & ~target] = 3
        colours = np.array([(236, 236, 236), (200, 228, 200), (44, 160, 44), (214, 39, 40)], dtype=np.uint8)
        return _stack(self.design, _grid(cells, colours, max(8, min(32, 240 // s))))


def _has_array(env: Any, name: str, ndim: int) -> bool:
    a = getattr(env, name, None)
    return isinstance(a, np.ndarray) and a.ndim == ndim and a.shape[0] == env.num_envs


def _frame_source(env: Any, design_picture: Callable[[], np.ndarray], camera: Callable[[], _MujocoCamera]) -> _Frames:
    """The frame source for ``env`` (see the module docstring); raises ``MujocoUnavailable`` or
    ``LookupError`` (no way to draw this env) with the reason."""
    if callable(getattr(env, "render_frame", None)):
        return _EnvFrames()
    if callable(getattr(env, "slot_data", None)):
        return _MujocoFrames(camera())
    if _has_array(env, "board", 3):
        return _BoardFrames(design_picture())
    if _has_array(env, "built", 2) and _has_array(env, "target", 2) and hasattr(env, "size"):
        return _PatternFrames(design_picture())
    raise LookupError(
        f"{type(env).__name__} has no frame renderer (render_frame(slot), MuJoCo slot_data, a board, "
        f"or built/target grids)"
    )


# -- files ----------------------------------------------------------------------------------------------
def _palette_for(frames: list[np.ndarray]):
    """One palette for all frames: 254 colours of a few sample frames plus the bar's colours (kept
    exact, so the bar tells consecutive frames apart)."""
    from PIL import Image

    picks = np.unique(np.linspace(0, len(frames) - 1, num=min(len(frames), 8)).round().astype(int))
    montage = Image.fromarray(np.concatenate([frames[i] for i in picks], axis=0))
    pal_img = montage.quantize(colors=254, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    pal = list(pal_img.getpalette() or [0, 0, 0])[: 254 * 3]
    while len(pal) < 254 * 3:
        pal += pal[:3]
    pal += [*_BAR_DONE, *_BAR_TODO]
    out = Image.new("P", (1, 1))
    out.putpalette(pal)
    return out


def _write_gif(path: Path, frames: list[np.ndarray], fps: float, written: dict[str, str]) -> int:
    """Writes the GIF; returns the frame duration in milliseconds (GIFs count hundredths of a
    second, and viewers slow frames under 20 ms down, so 50 fps is the fastest)."""
    from PIL import Image

    ms = max(20, int(round(1000.0 / fps / 10.0)) * 10)
    palette = _palette_for(frames)
    pics = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    buf = io.BytesIO()
    pics[0].save(buf, format="GIF", save_all=True, append_images=pics[1:], duration=ms, loop=0, optimize=False)
    _put(path, buf.getvalue(), written)
    return ms


def _write_mp4(path: Path, frames: list[np.ndarray], fps: float, written: dict[str, str]) -> None:
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    ph, pw = h + h % 2, w + w % 2  # yuv420p wants even sides
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")  # ffmpeg reads the format off the suffix
    try:
        writer = imageio_ffmpeg.write_frames(str(tmp), (pw, ph), fps=float(fps), macro_block_size=1,
                                             pix_fmt_in="rgb24", pix_fmt_out="yuv420p")
        writer.send(None)
        try:
            buf = np.zeros((ph, pw, 3), dtype=np.uint8)
            for f in frames:
                buf[:h, :w] = f
                writer.send(np.ascontiguousarray(buf))
        finally:
            writer.close()
        _put(path, tmp.read_bytes(), written)
    finally:
        tmp.unlink(missing_ok=True)


def _save_png(path: Path, img: np.ndarray, written: dict[str, str]) -> None:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(_as_rgb(img)).save(buf, format="PNG")
    _put(path, buf.getvalue(), written)


# -- the files it wrote ---------------------------------------------------------------------------------
MANIFEST = ".edison-show.json"


def _put(path: Path, data: bytes, written: dict[str, str]) -> None:
    """Replace ``path`` with ``data`` atomically and remember it (name -> SHA-256) as written here."""
    from edison.core.checkpoint import atomic_write_bytes

    atomic_write_bytes(path, data)
    written[path.name] = hashlib.sha256(data).hexdigest()


def _earlier(out: Path) -> dict[str, str]:
    """The files an earlier call wrote into ``out`` (name -> SHA-256); {} if none are known."""
    try:
        files = json.loads((out / MANIFEST).read_text(encoding="utf-8")).get("files", {})
    except (OSError, ValueError, RecursionError, AttributeError):
        return {}
    return {k: v for k, v in files.items() if isinstance(k, str) and isinstance(v, str) and "/" not in k} \
        if isinstance(files, dict) else {}


def _settle(out: Path, earlier: dict[str, str], written: dict[str, str], complete: bool) -> None:
    """After a complete call, remove the earlier call's outputs not written again, where they are
    still as written (a file changed since is someone's, and stays); then record what is ours."""
    from edison.core.checkpoint import atomic_write_json

    keep = dict(written)
    for name, digest in earlier.items():
        if name in written:
            continue
        path = out / name
        try:
            ours = path.is_file() and not path.is_symlink() and hashlib.sha256(path.read_bytes()).hexdigest() == digest
        except OSError:
            ours = False
        if ours and complete:
            path.unlink()
        elif ours:
            keep[name] = digest  # still ours: a later complete call may remove it
    atomic_write_json(out / MANIFEST, {"files": keep})


# -- the run --------------------------------------------------------------------------------------------
def _check_args(top, frames, fps, size, episode_seed) -> tuple[int, int, float, tuple[int, int], int]:
    def count(name, v, lo):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}; got {v!r}")
        return int(v)

    top = count("top", top, 1)
    frames = count("frames", frames, 0)
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"fps must be a positive number; got {fps!r}") from None
    if not (fps > 0 and np.isfinite(fps)):
        raise ValueError(f"fps must be a positive number; got {fps!r}")
    if isinstance(size, str) or not hasattr(size, "__len__") or len(size) != 2:
        raise ValueError(f"size must be (width, height); got {size!r}")
    size = (count("size width", size[0], 8), count("size height", size[1], 8))
    return top, frames, fps, size, count("episode_seed", episode_seed, 0)


def _load(run_dir: Path, task: Any):
    from edison.core.checkpoint import CheckpointError, list_checkpoints
    from edison.runs import load_run

    if not run_dir.exists():
        raise ValueError(f"{run_dir} does not exist")
    if not run_dir.is_dir():
        raise ValueError(f"{run_dir} is not a folder: pass an edison run folder")
    if not (run_dir / "config.json").is_file():
        raise ValueError(f"{run_dir} has no config.json: it is not an edison run folder")
    if not list_checkpoints(run_dir):
        raise ValueError(f"{run_dir} has no checkpoint (checkpoints/ckpt_*.pt) yet: nothing to show")
    try:
        return load_run(run_dir, task=task)
    except CheckpointError as err:
        raise ValueError(f"cannot show {run_dir}: {err}") from None


def show_run(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    top: int = 3,
    frames: int = 120,
    fps: float = 30,
    size: tuple[int, int] = (480, 360),
    episode_seed: int = 0,
    suite: str | None = None,
    rerank: bool = True,
    task: Any = None,
) -> dict[str, Any]:
    """Pictures of a run's ``top`` best designs and an animation of the best one (see the module
    docstring); ``size`` is ``(width, height)`` of MuJoCo pictures and frames, ``fps`` the
    animation's frame rate, ``task`` a task object for runs of a task that is not registered.

    Returns a dict: ``out_dir``, ``task``, ``iteration`` and ``env_steps`` (of the checkpoint),
    ``ranking`` (``"re-evaluated"`` or ``"saved"``), ``designs`` (per rank: ``rank``, ``png``,
    ``eval_return``, ``buffer_value``, ``description``, ``design`` as JSON), ``pngs``, ``gif`` and
    ``mp4`` (paths, ``None`` where not written), ``pictures`` and ``renderer`` (how pictures and
    frames were made), ``suite``, ``episode_seed``, ``episode_return`` and ``episode_steps`` (the
    whole episode), ``episode_end`` (``"terminated"`` or ``"truncated"``), ``frames`` (in the
    animation), ``shown_return`` (over the animated steps), ``frame_ms``, ``render_s_per_frame``
    (drawing time per frame, the policy and simulation excluded), ``skipped`` (output name ->
    reason) and ``notes`` (pictures that fell back to ``render_design``, a capped frame rate).
    Raises ``ValueError`` for a folder that is not a run with a checkpoint, and for bad arguments.
    """
    import edison.tasks  # noqa: F401  (registers the built-in tasks)

    top, frames, fps, size, episode_seed = _check_args(top, frames, fps, size, episode_seed)
    run_dir = Path(run_dir)
    trainer = _load(run_dir, task)
    task = trainer.task
    suite = suite or task.eval_suites()[0]
    out = Path(out_dir) if out_dir is not None else run_dir / SHOW_DIR
    out.mkdir(parents=True, exist_ok=True)
    earlier, written, complete = _earlier(out), {}, False

    if rerank or not trainer.ranked:
        trainer.evaluator.top_k = top
        ranked = trainer.evaluator.top(trainer.policy, trainer.buffer)
        ranking = "re-evaluated"
    else:
        ranked = trainer.ranked[:top]
        ranking = "saved"
    result: dict[str, Any] = {
        "run_dir": str(run_dir), "out_dir": str(out), "task": getattr(task, "name", type(task).__name__),
        "iteration": trainer.iteration, "env_steps": trainer.env_steps, "ranking": ranking, "designs": [],
        "pngs": [], "gif": None, "mp4": None, "pictures": "render_design", "renderer": None, "suite": suite,
        "episode_seed": episode_seed, "frame_ms": None, "render_s_per_frame": None, "skipped": {}, "notes": [],
    }
    env = task.make_control_env(1, suite)
    slot = np.zeros(1, dtype=np.int64)
    mujoco_env = callable(getattr(env, "slot_data", None)) and not callable(getattr(env, "render_frame", None))
    camera: list[_MujocoCamera] = []
    gl_error: list[str] = []

    def get_camera() -> _MujocoCamera:
        if gl_error:
            raise MujocoUnavailable(gl_error[0])
        if not camera:
            try:
                camera.append(_MujocoCamera(*size))
            except MujocoUnavailable as err:
                gl_error.append(str(err))
                raise
        return camera[0]

    try:
        # -- pictures
        notes = result["notes"]
        for k, r in enumerate(ranked, start=1):
            img = None
            if mujoco_env and not gl_error:
                env.reset(slot, [r.design], [episode_seed])
                sim = env.slot_data(0)
                if sim is None:
                    why = env.slot_error(0) if hasattr(env, "slot_error") else "no simulation"
                    notes.append(f"design {k}: render_design (it does not build: {why})")
                else:
                    try:
                        img = get_camera().render(*sim, frame=_framer(env, 0))
                        result["pictures"] = f"mujoco/{camera[0].backend}"
                    except MujocoUnavailable as err:
                        gl_error[:1] = [str(err)]
                        result["skipped"]["mujoco pictures"] = str(err)
            if img is None:
                img = task.render_design(r.design)
            path = out / f"design_{k}.png"
            _save_png(path, img, written)
            result["pngs"].append(str(path))
            result["designs"].append({
                "rank": k, "png": str(path), "eval_return": float(r.eval_return),
                "buffer_value": float(r.buffer_value), "description": task.describe_design(r.design),
                "design": task.design_to_json(r.design),
            })

        # -- the episode
        best = ranked[0].design
        source, why_not = None, ""
        if frames > 0:
            try:
                source = _frame_source(env, lambda: _as_rgb(task.render_design(best)), get_camera)
                result["renderer"] = source.kind
            except (LookupError, MujocoUnavailable) as err:
                why_not = str(err)
        else:
            why_not = "frames=0"
        env.reset(slot, [best], [episode_seed])
        if source is not None:
            source.start(env)
        policy = trainer.policy
        ret, steps, shown, drawn, draw_s = 0.0, 0, 0.0, [], 0.0
        font = None
        while True:
            actions, _ = policy.act("control", env.observe(slot), True, None)
            res = env.step(slot, actions)
            ret += float(res.reward[0])
            steps += 1
            if source is not None and steps <= frames:
                t0 = time.perf_counter()
                try:
                    img = _as_rgb(source.frame(env, res.info))
                except MujocoUnavailable as err:
                    why_not, source, drawn = str(err), None, []
                else:
                    if drawn and img.shape != drawn[0][0].shape:
                        why_not, source, drawn = f"frame {steps} changed size to {img.shape}", None, []
                    else:
                        drawn.append((img, steps, ret))
                        shown = ret
                draw_s += time.perf_counter() - t0
            if bool(res.terminated[0]) or bool(res.truncated[0]):
                end = "terminated" if bool(res.terminated[0]) else "truncated"
                break
        result.update(episode_return=ret, episode_steps=steps, episode_end=end, shown_return=shown,
                      frames=len(drawn))

        # -- the animation
        if drawn:
            t0 = time.perf_counter()
            n = len(drawn)
            font = _font(drawn[0][0].shape[0])
            images = [_decorate(img, i, n, s, r, font) for i, (img, s, r) in enumerate(drawn)]
            draw_s += time.perf_counter() - t0
            result["render_s_per_frame"] = draw_s / n
            gif = out / GIF_NAME
            result["frame_ms"] = _write_gif(gif, images, fps, written)
            result["gif"] = str(gif)
            if fps > 50:
                result["notes"].append(f"GIF frames last at least 20 ms: {GIF_NAME} plays at 50 fps, not {fps:g}")
            try:
                importlib.import_module("imageio_ffmpeg")
            except ImportError:
                result["skipped"][MP4_NAME] = "imageio-ffmpeg is not installed"
            else:
                try:
                    _write_mp4(out / MP4_NAME, images, fps, written)
                    result["mp4"] = str(out / MP4_NAME)
                except Exception as err:  # ffmpeg missing or failing: the GIF stands alone
                    result["skipped"][MP4_NAME] = f"ffmpeg failed: {type(err).__name__}: {err}"
        else:
            result["skipped"][GIF_NAME] = why_not
            result["skipped"][MP4_NAME] = why_not
        complete = True
    finally:
        if camera:
            camera[0].close()
        _settle(out, earlier, written, complete)
    return result
