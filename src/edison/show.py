"""Pictures and animations of the best designs of a training run.

``show_run(DIR)`` loads a run from its folder and newest checkpoint
(:func:`~edison.runs.load_run`, no training machinery) and writes into ``DIR/show/`` (or ``out_dir``):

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
The task draws, ``show_run`` only asks (see "Pictures and animations" in ``docs/tasks.md``).
Frames are the control env's :meth:`~edison.core.task.ControlEnv.render` of slot 0 after each
step, with ``env.render_size`` set to ``size`` (envs whose pictures have a size of their own keep
it): the robot tasks render the robot in MuJoCo from a camera that frames it and its ground and
follows it (:mod:`edison.tasks.robots.render`), the block tasks draw the design above the board
or grid of the episode. An env without ``render`` gets no animation, and ``skipped`` says so, as
it says why rendering failed (:class:`~edison.core.task.RenderError`). Each frame carries the step
and the return so far, and a progress bar along its bottom edge.

Design pictures: where the env's ``picture_at_reset`` is true (the robot tasks), its ``render``
right after a reset with the design and ``episode_seed``; otherwise, and for a design it cannot
draw, the task's :meth:`~edison.core.task.DesignTask.render_design` at its own size. Once the env
said it cannot render in this process (:class:`~edison.core.task.RenderUnavailable`: no OpenGL for
MuJoCo, say), ``show_run`` asks it for nothing more: the remaining pictures come from
``render_design`` and the animation is skipped with that reason.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from edison.core.task import RenderError, RenderUnavailable

__all__ = ["SHOW_DIR", "show_run"]

SHOW_DIR = "show"
GIF_NAME = "best.gif"
MP4_NAME = "best.mp4"

_BAR_DONE = (40, 40, 40)
_BAR_TODO = (200, 200, 200)
_WHITE = (255, 255, 255)


# -- frames -------------------------------------------------------------------------------------------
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


# -- files ----------------------------------------------------------------------------------------------
def _frame_ms(fps: float) -> int:
    """A GIF frame's duration in milliseconds: GIFs count hundredths of a second, and viewers slow
    frames under 20 ms down, so 50 fps is the fastest."""
    return max(20, int(round(1000.0 / fps / 10.0)) * 10)


def _write_gif(path: Path, frames: list[np.ndarray], ms: int, written: dict[str, str]) -> None:
    import imageio.v3 as iio

    _put(path, iio.imwrite("<bytes>", np.stack(frames), extension=".gif", plugin="pillow", duration=ms, loop=0),
         written)


def _write_mp4(path: Path, frames: list[np.ndarray], fps: float, written: dict[str, str]) -> None:
    import imageio.v3 as iio

    h, w = frames[0].shape[:2]
    video = np.zeros((len(frames), h + h % 2, w + w % 2, 3), dtype=np.uint8)  # yuv420p wants even sides
    video[:, :h, :w] = frames
    _put(path, iio.imwrite("<bytes>", video, extension=".mp4", plugin="FFMPEG", fps=float(fps), macro_block_size=1,
                           pixelformat="yuv420p"), written)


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
    docstring); ``size`` is ``(width, height)`` asked of the env's pictures and frames (the robot
    tasks' MuJoCo renders), ``fps`` the animation's frame rate, ``task`` a task object for runs of
    a task that is not registered.

    Returns a dict: ``out_dir``, ``task``, ``iteration`` and ``env_steps`` (of the checkpoint),
    ``ranking`` (``"re-evaluated"`` or ``"saved"``), ``designs`` (per rank: ``rank``, ``png``,
    ``eval_return``, ``buffer_value``, ``description``, ``design`` as JSON), ``pngs``, ``gif`` and
    ``mp4`` (paths, ``None`` where not written), ``pictures`` and ``renderer`` (what drew the
    pictures and the frames: ``"render_design"`` or the env's ``render``, e.g.
    ``"RobotEnv.render"``), ``suite``, ``episode_seed``, ``episode_return`` and ``episode_steps``
    (the whole episode), ``episode_end`` (``"terminated"`` or ``"truncated"``), ``frames`` (in the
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
    env.render_size = size
    renderer = f"{type(env).__name__}.render"
    slot = np.zeros(1, dtype=np.int64)
    unavailable = ""  # why the env cannot render in this process, once it said so

    try:
        # -- pictures
        for k, r in enumerate(ranked, start=1):
            img = None
            if env.picture_at_reset and not unavailable:
                env.reset(slot, [r.design], [episode_seed])
                try:
                    img = _as_rgb(env.render(0))
                    result["pictures"] = renderer
                except (RenderUnavailable, NotImplementedError) as err:
                    unavailable = result["skipped"]["pictures"] = str(err)
                except RenderError as err:
                    result["notes"].append(f"design {k}: render_design ({err})")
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
        draw, why_not = frames > 0 and not unavailable, unavailable or ("" if frames > 0 else "frames=0")
        env.reset(slot, [ranked[0].design], [episode_seed])
        policy = trainer.policy
        ret, steps, shown, drawn, draw_s = 0.0, 0, 0.0, [], 0.0
        while True:
            actions, _ = policy.act("control", env.observe(slot), True, None)
            res = env.step(slot, actions)
            ret += float(res.reward[0])
            steps += 1
            if draw and steps <= frames:
                t0 = time.perf_counter()
                try:
                    img = _as_rgb(env.render(0))
                except (RenderError, NotImplementedError) as err:
                    why_not, draw, drawn = str(err), False, []
                else:
                    if drawn and img.shape != drawn[0][0].shape:
                        why_not, draw, drawn = f"frame {steps} changed size to {img.shape}", False, []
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
            result["renderer"] = renderer
            t0 = time.perf_counter()
            n = len(drawn)
            font = _font(drawn[0][0].shape[0])
            images = [_decorate(img, i, n, s, r, font) for i, (img, s, r) in enumerate(drawn)]
            draw_s += time.perf_counter() - t0
            result["render_s_per_frame"] = draw_s / n
            gif = out / GIF_NAME
            result["frame_ms"] = _frame_ms(fps)
            _write_gif(gif, images, result["frame_ms"], written)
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
        _settle(out, earlier, written, complete)
    return result
