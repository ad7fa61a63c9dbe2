"""The ``edison`` command: train, resume, eval, sweep, report.

Every user error (unknown task or method, p outside [0, 1], an existing output folder, a corrupt
checkpoint, a file that is not JSON, ...) ends with one ``edison: error: ...`` line that says
what to change, and exit code 2; a run that fails (a full disk, a failing worker) ends with one
such line and exit code 1, Ctrl-C with exit code 130. The known exceptions become those lines in
:func:`main` alone. Nothing on disk is touched before the input has been checked.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

EXIT_USAGE = 2

from edison.core.task import DesignError  # noqa: E402  (light: numpy only)


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def _tasks() -> None:
    import edison.tasks  # noqa: F401  (registers the built-in tasks)


def _method(args: argparse.Namespace) -> tuple[str, float | None]:
    from edison.core.meta import check_p, parse_method

    method = args.method or "edison"
    if method == "fixed":
        name, p = "fixed", None  # p comes from --p (checked with the rest of the config)
    else:
        name, p = parse_method(method)
    if args.p is not None:
        if p is not None and p != args.p:
            raise UsageError(f"--method {method} and --p {args.p} disagree; give p once")
        check_p(args.p)
        p = args.p
    return name, p


def _check_backend(args: argparse.Namespace) -> None:
    """--backend ray needs Ray and a well-formed --ray-address (checked before anything is written)."""
    if args.backend != "ray":
        return
    from edison.core.workers import WorkerError
    from edison.distributed import check_ray

    try:
        check_ray(args.ray_address)
    except WorkerError as e:
        raise UsageError(str(e)) from None


def _task(name: str, task_args: dict[str, Any]):
    from edison.core.task import make_task

    try:
        return make_task(name, **task_args)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _resume_device(pairs: list[str]) -> str | None:
    """A resumed run takes ``--set learner_device=...`` (where it computes) and nothing else."""
    device = None
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key.strip() != "learner_device":
            raise UsageError(f"--resume DIR continues the run with the settings in DIR/config.json (they decide "
                             f"its results): drop --set {pair}; only --steps N and --set learner_device=... may change")
        device = value.strip()
    return device


def cmd_train(args: argparse.Namespace) -> int:
    from edison import training
    from edison.config import apply_overrides, resolve
    from edison.core.runfolder import claim
    from edison.launch import follow_parent

    follow_parent()  # a run of a sweep stops when the sweep dies
    _tasks()
    if args.resume:
        given = [flag for flag, value in (("--task", args.task), ("--out", args.out), ("--method", args.method),
                                          ("--p", args.p), ("--seed", args.seed), ("--workers", args.workers),
                                          ("--task-arg", args.task_arg), ("--design", args.design),
                                          ("--overwrite", args.overwrite)) if value not in (None, [], False)]
        if given:
            raise UsageError(f"--resume DIR continues the run with the settings in DIR/config.json, which a resumed "
                             f"run keeps (they decide its results): drop {', '.join(given)}; only --steps N may "
                             "change, to train to N env steps in all (and --set learner_device=..., where it computes)")
        _check_backend(args)
        device = _resume_device(args.set)
        from edison.core.checkpoint import list_checkpoints

        if args.checkpoint is None and (Path(args.resume) / "config.json").is_file() \
                and not list_checkpoints(args.resume):
            # Stopped before its first checkpoint: nothing to keep, so the run starts over.
            print(f"edison: {args.resume} has no checkpoint yet; starting the run from the beginning",
                  file=sys.stderr)
            cfg = training.read_config(args.resume)
            if args.steps is not None:
                cfg.steps = args.steps
            if device is not None:
                cfg = apply_overrides(cfg, [f"learner_device={device}"])
            trainer = training.start(cfg, args.resume, progress=not args.quiet, backend=args.backend,
                                     ray_address=args.ray_address)
        else:
            trainer = training.resume(args.resume, checkpoint=args.checkpoint, progress=not args.quiet,
                                      backend=args.backend, ray_address=args.ray_address, steps=args.steps,
                                      learner_device=device)
        if trainer.env_steps >= trainer.cfg.steps:
            with trainer.locked():
                if args.steps is not None:
                    trainer.write_config()
                summary = trainer.finish()
        else:
            summary = trainer.run()
        print(json.dumps(summary, indent=2))
        return 0
    if args.checkpoint:
        raise UsageError("--checkpoint FILE goes with --resume DIR (a new run starts from no checkpoint): drop it, "
                         "or add --resume")
    if not args.task:
        raise UsageError("--task is required (or --resume DIR)")
    if not args.out:
        raise UsageError("--out DIR is required: the run folder to write")
    # Everything is checked (method, config, task and its arguments, backend) before the run
    # folder is claimed: an --overwrite with a bad input leaves the old run as it was.
    method, p = _method(args)
    user: dict[str, Any] = {"task": args.task, "method": method, "p": p, "seed": 0 if args.seed is None else args.seed}
    if args.steps is not None:
        user["steps"] = args.steps
    if args.workers is not None:
        user["workers"] = args.workers
    task_args = dict(_kv(a) for a in args.task_arg)
    user["task_args"] = task_args
    task = _task(args.task, task_args)
    if args.design is not None:  # control-only training on this design (stored in config.json)
        user["design"] = json.loads(json.dumps(task.design_to_json(_read_design(task, args.design))))
    cfg = resolve(getattr(task, "train_defaults", {}), user, args.set)
    if cfg.task_args != task_args:  # --set task.KEY=VALUE: the task that trains is the config's
        task = _task(args.task, cfg.task_args)
    _check_backend(args)
    trainer = training.start(cfg, args.out, task=task, progress=not args.quiet, backend=args.backend,
                             ray_address=args.ray_address)
    with claim(Path(args.out), args.overwrite, "run"):  # deletes an old run (with --overwrite) last
        summary = trainer.run()
    print(json.dumps(summary, indent=2))
    return 0


def _backend_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", default="local", choices=["local", "inline", "ray"],
                        help="where rollouts run: local (this machine: in this process with one worker, else one "
                             "process per worker), inline (every worker in this process, for debugging), ray")
    parser.add_argument("--ray-address", default=None, metavar="ADDRESS",
                        help="with --backend ray: a running cluster (host:port); default: start a local one")


def _workers(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expects a number or auto (got {text!r})") from None


def _kv(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep:
        raise UsageError(f"--task-arg expects key=value (got {text!r})")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def cmd_eval(args: argparse.Namespace) -> int:
    from edison.runs import load_run

    _tasks()
    if args.episodes is not None and not 1 <= args.episodes <= 10**5:
        raise UsageError(f"--episodes must be an integer >= 1 and <= 100000 (got {args.episodes}): the episodes "
                         "each design is evaluated for; leave it out for the run's own eval_episodes")
    if args.designs_only and not args.design:
        raise UsageError("--designs-only evaluates only the --design files: name at least one "
                         "(--design FILE), or leave --designs-only out to evaluate the run's own designs")
    run = load_run(args.dir, checkpoint=args.checkpoint)
    evaluator = run.make_evaluator(episodes=args.episodes)
    task = run.task
    given = [(path, _read_design(task, path)) for path in args.design]
    out = {"run": str(args.dir), "iteration": run.iteration, "env_steps": run.env_steps,
           "episodes": evaluator.episodes}
    if not args.designs_only:
        metrics, design, ranked = evaluator.evaluate(run.policy, run.buffer)
        out.update(metrics)
        out["eval_design"] = {"description": task.describe_design(design), "design": task.design_to_json(design)}
        out["top_designs"] = [
            {"rank": i + 1, "eval_return": r.eval_return, "buffer_value": r.buffer_value, "reeval_score": r.score,
             "description": task.describe_design(r.design), "design": task.design_to_json(r.design)}
            for i, r in enumerate(ranked)
        ]
    if given:
        rets = evaluator.design_returns(run.policy, [d for _, d in given])
        out["given_designs"] = [
            {"file": str(path), "eval_return": float(r), "description": task.describe_design(d)}
            for (path, d), r in zip(given, rets)
        ]
    print(json.dumps(out, indent=2))
    return 0


def _read_design(task, path: str):
    """A design file: the JSON a run writes in designs/ (``{"design": ...}``) or the bare design."""
    from edison.core.task import read_design_file

    try:
        return read_design_file(task, path)
    except DesignError as e:
        raise UsageError(str(e)) from None


def cmd_sweep(args: argparse.Namespace) -> int:
    from edison.sweep import run_sweep

    _tasks()
    run_sweep(task=args.task, methods=args.methods, seeds=args.seeds, steps=args.steps, out=Path(args.out),
              jobs=args.jobs, overrides=args.set, task_args=[_kv(a) for a in args.task_arg],
              overwrite=args.overwrite, threshold=args.threshold,
              backend=args.backend, ray_address=args.ray_address, progress_every=args.progress_every)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from edison.tasks.robots.export import export_mjcf

    _tasks()
    from edison.core.runfolder import check_path

    check_path(Path(args.out))
    try:
        path = export_mjcf(args.dir, args.out, rank=args.rank, overwrite=args.overwrite)
    except FileExistsError:
        raise UsageError(f"{args.out} already exists; pass --overwrite to replace it") from None
    except IsADirectoryError:
        raise UsageError(f"--out {args.out} is a folder; give a file name such as best.xml") from None
    except NotADirectoryError as e:
        raise UsageError(f"--out {args.out} cannot be written: {e}") from None
    except OSError as e:
        raise UsageError(_unwritable(args.out, e)) from None
    print(path)
    return 0


def _unwritable(out: str, e: OSError) -> str:
    from edison.core.runfolder import os_reason

    return f"--out {out} cannot be written ({os_reason(e)}); choose a path in a folder you can write"


def cmd_show(args: argparse.Namespace) -> int:
    from edison.show import show_run

    _tasks()
    if args.out is not None:
        from edison.core.runfolder import check_path

        check_path(Path(args.out))
    try:
        out = show_run(args.dir, out_dir=args.out, top=args.top, frames=args.frames, fps=args.fps,
                       episode_seed=args.seed)
    except OSError as e:
        folder = args.out or str(Path(args.dir) / "show")
        if e.filename is not None and not str(e.filename).startswith(folder):
            raise  # not a file of --out: reported as a file edison cannot use
        raise UsageError(_unwritable(folder, e)) from None
    for d in out.get("designs", []):
        d.pop("design", None)  # the full design JSON stays in DIR/designs/
    print(json.dumps(out, indent=2, default=str))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from edison.report import write_report

    path = write_report(Path(args.dir), threshold=args.threshold)
    print(path)
    return 0


class _Parser(argparse.ArgumentParser):
    """Command-line syntax errors are one line too, pointing at --help instead of printing the usage."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"edison: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="edison", description="Design and control with reinforcement learning (EDiSon).")
    sub = ap.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train one run (or --resume one)")
    t.add_argument("--task", help="task name (tetris, pattern, ...)")
    t.add_argument("--method", default=None,
                   help="edison (default) | transform2act | exploit | fixed (with --p) | fixed:P")
    t.add_argument("--p", type=float, default=None, help="design-from-scratch probability of method fixed")
    t.add_argument("--seed", type=int, default=None, help="seed of every random stream (default 0)")
    t.add_argument("--steps", type=int, default=None,
                   help="environment steps to train (task default otherwise); with --resume: the run's new total")
    t.add_argument("--out", help="run folder to create")
    t.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its newest checkpoint "
                                                   "(with --steps N: extend or shorten it to N env steps)")
    t.add_argument("--checkpoint", help="with --resume/eval: a specific checkpoint file")
    t.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value")
    t.add_argument("--task-arg", action="append", default=[], metavar="KEY=VALUE", help="task constructor argument")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--workers", type=_workers, default=None,
                   help="rollout workers, a number or auto (config key workers; default 1, robot tasks auto)")
    t.add_argument("--design", metavar="FILE", default=None,
                   help="train only the controller, on this fixed design (JSON, as in a run's designs/best_1.json): "
                        "no design stage, no bandits")
    _backend_args(t)
    t.set_defaults(fn=cmd_train)

    e = sub.add_parser("eval", help="re-evaluate a run's policies and best designs (prints JSON)")
    e.add_argument("dir")
    e.add_argument("--checkpoint", help="a specific checkpoint file (default: newest)")
    e.add_argument("--episodes", type=int, default=None, help="episodes per design (default: the run's)")
    e.add_argument("--design", action="append", default=[], metavar="FILE",
                   help="control this design (JSON, as in DIR/designs/) with the trained policy, "
                        "beside the run's own designs unless --designs-only")
    e.add_argument("--designs-only", action="store_true",
                   help="evaluate only the --design files, not the run's own from-scratch and best designs")
    e.set_defaults(fn=cmd_eval)

    s = sub.add_parser("sweep", help="train every (method, seed) pair and write a report")
    s.add_argument("--task", required=True)
    s.add_argument("--methods", default="edison,transform2act,fixed:0.5,exploit")
    s.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per method")
    s.add_argument("--steps", type=int, default=None)
    s.add_argument("--out", required=True)
    s.add_argument("--jobs", type=int, default=None, help="runs in parallel (default: the core count)")
    s.add_argument("--threshold", type=float, default=None, help="report steps to reach this eval return")
    s.add_argument("--overwrite", action="store_true")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--task-arg", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--backend", default="local", choices=["local", "ray"],
                   help="local: --jobs runs at a time on this machine; ray: every run a Ray actor on the cluster")
    s.add_argument("--ray-address", default=None, metavar="ADDRESS",
                   help="with --backend ray: a running cluster (host:port); default: start a local one")
    s.add_argument("--progress-every", type=float, default=600.0, metavar="SECONDS",
                   help="seconds between progress lines while local runs train (default 600)")
    s.set_defaults(fn=cmd_sweep)

    x = sub.add_parser("export", help="write a robot run's best design as a standalone MJCF file")
    x.add_argument("dir")
    x.add_argument("--out", required=True, help="the .xml file to write")
    x.add_argument("--rank", type=int, default=1, help="which best design (1 = the best)")
    x.add_argument("--overwrite", action="store_true")
    x.set_defaults(fn=cmd_export)

    v = sub.add_parser("show", help="pictures of a run's best designs and an animation of the best")
    v.add_argument("dir")
    v.add_argument("--out", default=None, help="folder for the pictures (default DIR/show)")
    v.add_argument("--top", type=int, default=3)
    v.add_argument("--frames", type=int, default=120, help="control steps in the animation")
    v.add_argument("--fps", type=int, default=30)
    v.add_argument("--seed", type=int, default=0, help="episode seed of the animation")
    v.set_defaults(fn=cmd_show)

    r = sub.add_parser("report", help="(re)write a sweep's report.md and plots from its runs")
    r.add_argument("dir")
    r.add_argument("--threshold", type=float, default=None)
    r.set_defaults(fn=cmd_report)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code = _command(args)
    except KeyboardInterrupt:  # while the libraries load (torch takes seconds): nothing started yet
        print("edison: interrupted", file=sys.stderr)
        code = 130
    # A KeyboardInterrupt that ended code run from a string (exec of source: dataclasses and
    # namedtuples build their methods so as modules load) leaves CPython a flag, even once it is
    # handled, and under `python -m` (how sweeps and grids start runs) the process then ends by
    # SIGINT instead of with this code. Every exec of a string clears the flag first.
    exec("")
    return code


def _command(args: argparse.Namespace) -> int:
    """Run the parsed command; its known errors become one ``edison: error:`` line and an exit code."""
    from edison.config import ConfigError
    from edison.core import interrupt
    from edison.core.checkpoint import CheckpointError, OutputError
    from edison.core.task import DesignError
    from edison.core.workers import WorkerError
    from edison.sweep import SweepFailed

    try:
        # Remembered from the command's start, not only once a run trains: a Ctrl-C that Python
        # drops in a finalizer while the run is set up (its workers starting) still stops it.
        with interrupt.remembered():
            return int(args.fn(args) or 0)
    except (UsageError, ConfigError, CheckpointError, DesignError, ValueError) as e:
        print(f"edison: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except OutputError as e:
        print(f"edison: error: {e}", file=sys.stderr)
        return 1
    except (WorkerError, SweepFailed) as e:
        print(f"edison: error: {e}", file=sys.stderr)  # a run's error says where it can continue from
        return 1
    except OSError as e:  # a file the command needs and cannot use, where no other message names it
        from edison.core.runfolder import os_reason

        where = f"{e.filename}: " if e.filename else ""
        print(f"edison: error: cannot use {where}{os_reason(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        run = (args.resume or args.out) if args.command == "train" else None
        how = (f"; continue with `edison train --resume {run}`" if run else
               "; run the same sweep command to continue it" if args.command == "sweep" else "")
        print(f"edison: interrupted{how}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
