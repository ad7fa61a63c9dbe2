"""Export of trained robot designs as standalone MuJoCo models.

A training run keeps its best designs in ``designs/best_{rank}.json`` (``{"rank", "eval_return",
"buffer_value", "description", "design"}``) next to ``config.json`` (``{"task", "task_args", ...}``).
:func:`load_best_design` reads one of them back as a :class:`~edison.tasks.robots.body.Robot`;
:func:`standalone_mjcf` turns a robot into one self-contained MJCF file (no includes, no asset
files; the Gap Crosser terrain is part of it), and :func:`export_mjcf` does both and writes the
file atomically.

The exported model is exactly the one the training environment simulates
(:func:`~edison.tasks.robots.env.robot_model_xml`: the layout of
:mod:`edison.tasks.robots.mjcf` plus the sibling contact exclusions), with a comment header that
names the task and describes the design, and a keyframe ``start``: the pose an episode starts
from before its reset noise (planar robots raised until they no longer touch the ground, the 3D
root at its reset height). ``qpos0`` is left as the compiler makes it, so body positions at
``qpos0`` match :func:`~edison.tasks.robots.mjcf.build_model`.

Load it with ``mujoco.MjModel.from_xml_path(path)``; look at it with
``python -m mujoco.viewer --mjcf=path``.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any, Sequence

import mujoco
import numpy as np

from edison.core.checkpoint import atomic_write_text
from edison.core.jsonfile import read_json
from edison.core.task import DesignError
from edison.tasks.robots import body as rb
from edison.tasks.robots.env import robot_model_xml, start_pose
from edison.tasks.robots.mjcf import number
from edison.tasks.robots.specs import SPECS, RobotSpec

__all__ = ["export_mjcf", "load_best_design", "read_best_entry", "standalone_mjcf", "start_qpos"]


# -- reading a run folder ------------------------------------------------------------------------
def _check_rank(rank: Any) -> int:
    if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or rank < 1:
        raise ValueError(f"rank must be an integer >= 1 (1 is the best design); got {rank!r}")
    return int(rank)


def _robot_task(name: str, task_args: dict[str, Any], where: str):
    """The run's task object, which must be a robot task."""
    import edison.tasks  # noqa: F401  (registers the built-in tasks)
    from edison.core.task import make_task, task_names
    from edison.tasks.robots.task import RobotTask

    robot_names = ", ".join(sorted(SPECS))
    if name not in task_names():
        raise ValueError(
            f"{where} is a run of task {name!r}, which is not a registered task here; "
            f"only robot designs ({robot_names}) export to MuJoCo"
        )
    try:
        task = make_task(name, **task_args)
    except ValueError as err:
        raise ValueError(f"{where}: the run's task cannot be rebuilt from its config: {err}") from None
    if not isinstance(task, RobotTask):
        raise ValueError(
            f"{where} is a run of task {name!r}, which is not a robot task; "
            f"only robot designs ({robot_names}) export to MuJoCo"
        )
    return task


def read_best_entry(run_dir: str | os.PathLike, rank: int = 1) -> tuple[str, dict[str, Any], rb.Robot, dict[str, Any]]:
    """Like :func:`load_best_design`, plus the whole ``best_{rank}.json`` object as a fourth item."""
    rank = _check_rank(rank)
    run = Path(run_dir)
    if not run.exists():
        raise ValueError(f"{run} does not exist")
    if not run.is_dir():
        raise ValueError(f"{run} is not a folder; pass the folder of a training run")
    cfg_path = run / "config.json"
    if not cfg_path.is_file():
        raise ValueError(f"{run} is not an edison run folder: it has no config.json")
    cfg = read_json(cfg_path, "run config", ValueError)
    if not isinstance(cfg, dict):
        raise ValueError(f"run config {cfg_path} must be a JSON object, got {type(cfg).__name__}")
    name = cfg.get("task")
    if not isinstance(name, str) or not name:
        raise ValueError(f"run config {cfg_path} names no task (its 'task' is {name!r})")
    task_args = cfg.get("task_args", {})
    if task_args is None:
        task_args = {}
    if not isinstance(task_args, dict):
        raise ValueError(f"run config {cfg_path}: 'task_args' must be an object, got {type(task_args).__name__}")
    task = _robot_task(name, dict(task_args), str(run))

    path = run / "designs" / f"best_{rank}.json"
    if not path.is_file():
        have = sorted(
            int(p.stem[5:]) for p in (run / "designs").glob("best_*.json") if p.stem[5:].isdigit()
        )
        found = f"the run has designs of rank {', '.join(map(str, have))}" if have else (
            "the run has no best designs yet (they are written at each checkpoint)"
        )
        raise DesignError(f"no design of rank {rank} in {run}: {path} does not exist; {found}")
    entry = read_json(path, "design file", DesignError)
    if not isinstance(entry, dict) or "design" not in entry:
        raise DesignError(f"design file {path} has no 'design' entry; it is not a best-design file")
    try:
        robot = task.design_from_json(entry["design"])
    except DesignError as err:
        raise DesignError(f"design file {path}: {err}") from None
    return name, dict(task_args), robot, entry


def load_best_design(run_dir: str | os.PathLike, rank: int = 1) -> tuple[str, dict[str, Any], rb.Robot]:
    """``(task_name, task_args, robot)`` of the rank-``rank`` design of a training run.

    Reads ``config.json`` and ``designs/best_{rank}.json`` of ``run_dir``. A folder that is not a
    run, a run of a task that is not a robot task, or a broken config raise ``ValueError``; a
    missing or corrupt design file raises :class:`~edison.core.task.DesignError` (a
    ``ValueError`` too). Messages name the file and the reason.
    """
    name, task_args, robot, _ = read_best_entry(run_dir, rank)
    return name, task_args, robot


# -- the standalone model ------------------------------------------------------------------------
def _comment_safe(text: str) -> str:
    """Text that may stand inside an XML comment (no ``--``, no trailing ``-``)."""
    out = str(text).replace("\r", " ")
    while "--" in out:
        out = out.replace("--", "- -")
    return out[:-1] + "- " if out.endswith("-") else out


def start_qpos(model: mujoco.MjModel, spec: RobotSpec) -> np.ndarray:
    """The pose an episode of the training environment starts from, before its reset noise
    (:func:`~edison.tasks.robots.env.start_pose` without noise): ``qpos0``; 3D: the root at
    ``spec.reset_root_z``; where ``spec.reset_raise_until_free`` (Gap Crosser): raised in steps
    of ``spec.reset_raise_step`` until no robot geom touches the ground.
    """
    data = mujoco.MjData(model)
    start_pose(model, data, spec)
    return data.qpos.copy()


def _header(robot: rb.Robot, spec: RobotSpec, description: str | None, notes: Sequence[str]) -> str:
    n = robot.n_bodies
    depth = max(b.depth for b in robot.bodies)
    lines = [
        "edison robot design, exported as a standalone MuJoCo model",
        f"task: {spec.name} (plane {spec.plane})",
        f"design: {description if description else f'{n} bodies, depth {depth}'}",
        *notes,
        "",
        *rb.describe(robot).splitlines(),
        "",
        f"layout: bodies b0..b{n - 1} (b0 is the root), hinge j<i> and motor m<i> on every other body",
        "  (actuator k drives body k + 1, ctrlrange -1..1, gear from the design)",
        f"control: each action is held for {spec.frame_skip} steps of {number(spec.timestep)} s "
        f"(control dt {number(spec.control_dt)} s); episodes last at most {spec.max_episode_steps} actions",
        "keyframe 'start': the initial pose; episodes start there with U(-r, r) noise on qpos and qvel, "
        f"r = {number(spec.reset_noise)}",
        "load: mujoco.MjModel.from_xml_path(path); view: mujoco.viewer.launch(model)",
    ]
    if spec.terrain is not None:
        t = spec.terrain
        lines.insert(
            3 + len(notes),
            f"terrain: Transform2Act's gap height field, ground from x {number(t.x_start)} to {number(t.x_end)}, "
            f"top z {number(t.top)}, pits at z {number(t.bottom)}, a gap every {t.period:.4f} m",
        )
    body = "\n".join(("  " + _comment_safe(s)).rstrip() for s in lines)
    return "<!--\n" + body + "\n-->\n"


def standalone_mjcf(
    robot: rb.Robot,
    spec: RobotSpec | None = None,
    description: str | None = None,
    notes: Sequence[str] = (),
) -> str:
    """One complete MJCF document of ``robot`` that MuJoCo loads with nothing else.

    ``spec`` defaults to the robot's task spec (a different one raises ``ValueError``).
    ``description`` (default: the number of bodies and the depth) and ``notes`` (extra lines)
    go into the comment header. A design MuJoCo cannot build raises
    :class:`~edison.core.task.DesignError`, so no unloadable file is ever written.
    """
    if not isinstance(robot, rb.Robot):
        raise DesignError(f"not a robot design: {type(robot).__name__}")
    spec = robot.spec if spec is None else spec
    if spec.name != robot.spec_name:
        raise ValueError(f"robot is for task {robot.spec_name!r} but spec is {spec.name!r}")
    xml = robot_model_xml(robot, spec)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
        qpos = start_qpos(model, spec)
    except Exception as err:
        raise DesignError(f"the {spec.name} design does not build in MuJoCo: {type(err).__name__}: {err}") from None
    if not np.isfinite(qpos).all():
        raise DesignError(f"the {spec.name} design has no finite initial pose")
    key = (
        "<keyframe>\n"
        f'<key name="start" qpos="{" ".join(number(v) for v in qpos)}"/>\n'
        "</keyframe>\n"
    )
    end = xml.rindex("</mujoco>")
    return _header(robot, spec, description, tuple(notes)) + xml[:end] + key + xml[end:]


_KINDS = [(stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")]


def _check_target(out: Path, overwrite: bool) -> None:
    """``out`` may be written: nothing there, or a regular file and ``overwrite``; its nearest
    existing parent is a folder. Reads only."""
    try:
        st = os.lstat(out)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        st = None  # a parent is a file: reported below
    except OSError as e:
        from edison.core.runfolder import os_reason

        raise ValueError(f"{out} cannot be used ({os_reason(e)}); choose another path") from None
    if st is None:
        for parent in out.parents:
            if os.path.lexists(parent):
                if not parent.is_dir():
                    raise NotADirectoryError(f"{parent} is a file, not a folder, so {out} cannot be created")
                return
        return
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(f"{out} is a folder; pass the path of the .xml file to write")
    if not stat.S_ISREG(st.st_mode):
        what = next((name for test, name in _KINDS if test(st.st_mode)), "not a regular file")
        raise ValueError(f"{out} is {what}; only a regular file is ever replaced: choose another path")
    if not overwrite:
        raise FileExistsError(f"{out} already exists; pass overwrite=True to replace it")


def export_mjcf(
    run_dir: str | os.PathLike,
    out_path: str | os.PathLike,
    rank: int = 1,
    overwrite: bool = False,
) -> Path:
    """Write the rank-``rank`` design of a training run as a standalone MJCF file; returns its path.

    The file is written to a temporary sibling and moved into place, so a reader never sees a
    partial file. An existing ``out_path`` raises ``FileExistsError`` unless ``overwrite``; only a
    regular file is ever replaced (anything else there, a link, a named pipe, a device, raises
    ``ValueError``). Missing parent folders are created (``NotADirectoryError`` if a parent is a
    file). Errors of :func:`load_best_design` propagate.
    """
    out = Path(out_path)
    _check_target(out, overwrite)
    name, task_args, robot, entry = read_best_entry(run_dir, rank)
    notes = [f"run: {Path(run_dir).resolve()} (task {name!r}, design rank {_check_rank(rank)})"]
    scores = [
        f"{key.replace('_', ' ')} {float(entry[key]):.6g}"
        for key in ("eval_return", "buffer_value")
        if isinstance(entry.get(key), (int, float)) and not isinstance(entry.get(key), bool)
    ]
    if scores:
        notes.append("scores: " + ", ".join(scores))
    if task_args:
        notes.append("task_args: " + json.dumps(task_args, sort_keys=True))
    desc = entry.get("description")
    text = standalone_mjcf(robot, robot.spec, description=desc if isinstance(desc, str) else None, notes=notes)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, text)
    return out
