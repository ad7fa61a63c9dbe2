"""Every user error is one ``edison: error: ...`` line that says what to change (exit code 2 for
bad input, 1 for a run that fails), never a traceback: broken files of every kind, odd output
paths, bad checkpoints, flags that a resumed run cannot take, Ctrl-C with worker processes."""

from __future__ import annotations

import csv
import fractions
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from edison.cli import main
from edison.core.checkpoint import list_checkpoints
from edison.core.trainer import TIMING_COLUMNS
from interrupt import as_in_a_background_job, as_in_a_terminal, signalled

TINY = ["--set", "batch_size=500", "--set", "minibatch=250", "--set", "epochs=1", "--set", "hidden=[16,16]",
        "--set", "eval_episodes=1", "--set", "top_k=2", "--set", "num_envs=4", "--set", "checkpoint_every=1",
        "--task-arg", "height=8", "--quiet"]
SRC = str(Path(__file__).resolve().parents[1] / "src")
DEEP = "[" * 100_000


def one_error(capsys, code_was: int, code: int = 2) -> str:
    msg = capsys.readouterr().err
    assert code_was == code, msg
    assert msg.startswith("edison: error:") and msg.count("\n") == 1, msg
    assert "Traceback" not in msg
    return msg


def rows(run_dir: Path):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def made_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("errors") / "run"
    assert main(["train", "--task", "tetris", "--seed", "2", "--steps", "1000", "--out", str(out), *TINY]) == 0
    return out


@pytest.fixture
def run(made_run, tmp_path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(made_run, copy)
    return copy


# -- 1. deeply nested JSON ------------------------------------------------------------------------------
def test_deeply_nested_design_file_for_eval(run, tmp_path, capsys):
    deep = tmp_path / "deep.json"
    deep.write_text(DEEP)
    msg = one_error(capsys, main(["eval", str(run), "--design", str(deep)]))
    assert str(deep) in msg and "nested" in msg


@pytest.mark.parametrize("command", [["train", "--resume"], ["eval"], ["show"]])
def test_deeply_nested_config_json(run, capsys, command):
    (run / "config.json").write_text(DEEP)
    msg = one_error(capsys, main([*command, str(run)]))
    assert str(run / "config.json") in msg and "nested" in msg


def test_deeply_nested_best_design_for_export(robot_design_run, tmp_path, capsys):
    best = robot_design_run / "designs" / "best_1.json"
    best.write_text(DEEP)
    msg = one_error(capsys, main(["export", str(robot_design_run), "--out", str(tmp_path / "x.xml")]))
    assert str(best) in msg and "nested" in msg
    (robot_design_run / "config.json").write_text(DEEP)
    msg = one_error(capsys, main(["export", str(robot_design_run), "--out", str(tmp_path / "x.xml")]))
    assert str(robot_design_run / "config.json") in msg and "nested" in msg
    assert not (tmp_path / "x.xml").exists()


def test_deeply_nested_best_design_given_to_eval(run, capsys):
    best = run / "designs" / "best_1.json"
    best.write_text(DEEP)
    msg = one_error(capsys, main(["eval", str(run), "--design", str(best)]))
    assert str(best) in msg and "nested" in msg


# -- 2. a number too large -----------------------------------------------------------------------------
def test_huge_integer_robot_attribute(robot_design_run, tmp_path, capsys):
    best = robot_design_run / "designs" / "best_1.json"
    entry = json.loads(best.read_text())
    entry["design"]["bodies"][1]["u"][2] = 10**400
    best.write_text(json.dumps(entry))
    msg = one_error(capsys, main(["export", str(robot_design_run), "--out", str(tmp_path / "x.xml")]))
    assert str(best) in msg and "body 1" in msg and "attribute" in msg and "too large" in msg
    entry["design"]["bodies"][1]["u"][2] = 7
    best.write_text(json.dumps(entry).replace(", 7,", ", " + "9" * 5000 + ",", 1))  # past Python's digit limit
    msg = one_error(capsys, main(["export", str(robot_design_run), "--out", str(tmp_path / "x.xml")]))
    assert str(best) in msg


# -- 3. files that are not UTF-8 -----------------------------------------------------------------------
def test_design_file_that_is_not_utf8(run, tmp_path, capsys):
    bad = tmp_path / "latin1.json"
    bad.write_bytes('{"blocks": "\u00e9"}'.encode("latin-1"))
    msg = one_error(capsys, main(["eval", str(run), "--design", str(bad)]))
    assert str(bad) in msg and "UTF-8" in msg


@pytest.mark.parametrize("command", [["train", "--resume"], ["eval"], ["show"]])
def test_config_json_that_is_not_utf8(run, capsys, command):
    cfg = run / "config.json"
    cfg.write_bytes(b'{"task": "t\xe9tris"}')
    msg = one_error(capsys, main([*command, str(run)]))
    assert str(cfg) in msg and "UTF-8" in msg


# -- 4, 5. output paths that cannot be written -----------------------------------------------------------
def test_out_folder_name_too_long(tmp_path, capsys):
    out = tmp_path / ("x" * 300)
    msg = one_error(capsys, main(["train", "--task", "tetris", "--steps", "500", "--out", str(out), *TINY]))
    assert "--out" in msg and "too long" in msg and "255" in msg
    msg = one_error(capsys, main(["sweep", "--task", "tetris", "--methods", "edison", "--seeds", "1",
                                  "--out", str(out)]))
    assert "--out" in msg and "too long" in msg


def test_export_and_show_out_too_long(robot_design_run, run, tmp_path, capsys):
    msg = one_error(capsys, main(["export", str(robot_design_run), "--out", str(tmp_path / ("x" * 300 + ".xml"))]))
    assert "--out" in msg and "too long" in msg
    msg = one_error(capsys, main(["show", str(run), "--out", str(tmp_path / ("y" * 300)), "--frames", "0"]))
    assert "--out" in msg and "too long" in msg


def test_export_into_a_folder_that_cannot_be_written(robot_design_run, capsys):
    msg = one_error(capsys, main(["export", str(robot_design_run), "--out", "/proc/x.xml"]))
    assert "--out /proc/x.xml" in msg and "cannot be written" in msg


# -- 6. Ctrl-C with worker processes ------------------------------------------------------------------
def test_ctrl_c_with_workers_is_one_message_naming_the_folder(tmp_path):
    out = tmp_path / "interrupted"
    cmd = [sys.executable, "-m", "edison.cli", "train", "--task", "tetris", "--workers", "2", "--steps", "10000000",
           "--out", str(out), *TINY]
    # A terminal's Ctrl-C reaches the whole process group: the driver and its workers.
    # ... with SIGINT's default disposition, as under a terminal: a shell starts background jobs
    # with SIGINT ignored, which the run (rightly) keeps, and would then never see the Ctrl-C.
    rc, _, err = signalled(cmd, lambda: bool(list_checkpoints(out)),  # the workers are collecting
                           lambda proc: os.killpg(proc.pid, signal.SIGINT), settle=1.0,
                           env=dict(os.environ, PYTHONPATH=SRC),
                           preexec_fn=as_in_a_terminal)
    time.sleep(0.5)  # worker processes, if any outlived the driver, have written what they would
    assert rc == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines() == [f"edison: interrupted; continue with `edison train --resume {out}`"], err


def test_ctrl_c_while_the_libraries_load_is_one_line(tmp_path):
    """A Ctrl-C in the seconds torch takes to load (before any command starts) ends in one line
    and exit code 130, not a traceback through torch's import; nothing is written."""
    out = tmp_path / "never"
    # a real SIGINT, sent by the process to itself as the command starts importing what it needs
    code = ("import os, signal, sys\n"
            "class CtrlC:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'edison.config':\n"
            "            os.kill(os.getpid(), signal.SIGINT)\n"
            "sys.meta_path.insert(0, CtrlC())\n"
            "from edison.cli import main\n"
            f"sys.exit(main(['train', '--task', 'tetris', '--out', {str(out)!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=SRC),
                       preexec_fn=as_in_a_terminal)
    assert r.returncode == 130, r.stderr
    assert r.stderr == "edison: interrupted\n"
    assert not out.exists()


def test_a_ctrl_c_inside_code_run_from_a_string_still_exits_130(tmp_path):
    """CPython flags a KeyboardInterrupt that ends code run from a string (``exec`` of source, as
    dataclasses and namedtuples build their methods while modules load) and, under ``python -m``
    (how sweeps and grids start their runs), ends the process by SIGINT after its exit code
    was chosen, even when the interrupt was handled: exit -2 to ``subprocess``, not 130."""
    out = tmp_path / "never"
    (tmp_path / "ctrl_c_in_exec.py").write_text(
        "import os, signal, sys\n"
        "class CtrlC:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'edison.config':  # a real SIGINT, taken inside code exec'd from source\n"
        "            exec('os.kill(os.getpid(), signal.SIGINT)\\nsum(range(100_000))', {'os': os, 'signal': signal})\n"
        "sys.meta_path.insert(0, CtrlC())\n"
        "from edison.cli import main\n"
        f"sys.exit(main(['train', '--task', 'tetris', '--out', {str(out)!r}]))\n")
    r = subprocess.run([sys.executable, "-m", "ctrl_c_in_exec"], capture_output=True, text=True, cwd=tmp_path,
                       env=dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{SRC}"), preexec_fn=as_in_a_terminal)
    assert r.returncode == 130, r.stderr
    assert r.stderr == "edison: interrupted\n"
    assert not out.exists()


def test_a_ctrl_c_python_drops_while_a_run_is_set_up_still_stops_it(tmp_path):
    """Python drops a KeyboardInterrupt raised in a finalizer ("Exception ignored in ..."). One
    that comes while the run is being set up (before it trains) still stops it, at once."""
    out = tmp_path / "run"
    # a real SIGINT, taken by the handler inside an object's __del__ as the command loads its trainer
    code = ("import os, signal, sys\n"
            "class Finalized:\n"
            "    def __del__(self):\n"
            "        os.kill(os.getpid(), signal.SIGINT)\n"
            "        sum(range(100_000))\n"
            "class CtrlC:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'edison.training':\n"
            "            Finalized()\n"
            "sys.meta_path.insert(0, CtrlC())\n"
            "from edison.cli import main\n"
            f"sys.exit(main(['train', '--task', 'tetris', '--steps', '1000', '--quiet', '--out', {str(out)!r},"
            f" *{TINY!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=SRC),
                       preexec_fn=as_in_a_terminal)
    assert r.returncode == 130, r.stdout + r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"edison: interrupted; continue with `edison train --resume {out}`"
    assert not (out / "summary.json").exists()


def test_sigterm_stops_a_run_with_workers_as_ctrl_c_does(tmp_path):
    """``kill`` (or a batch scheduler) sends the driver alone a SIGTERM, here with SIGINT ignored
    as in a background job: the run stops as on a Ctrl-C, stops its workers and frees its folder."""
    out = tmp_path / "terminated"
    cmd = [sys.executable, "-m", "edison.cli", "train", "--task", "tetris", "--workers", "2", "--steps", "10000000",
           "--out", str(out), *TINY]
    driver = []
    rc, _, err = signalled(cmd, lambda: bool(list_checkpoints(out)),
                           lambda proc: (driver.append(proc.pid), os.kill(proc.pid, signal.SIGTERM)), settle=1.0,
                           env=dict(os.environ, PYTHONPATH=SRC),
                           preexec_fn=as_in_a_background_job)
    assert rc == 130, err
    assert err.strip().splitlines() == [f"edison: interrupted; continue with `edison train --resume {out}`"], err
    from edison.core.runfolder import lock_folder

    lock_folder(out).release()  # free: no run holds it
    with pytest.raises(ProcessLookupError):  # the workers (in the run's process group) are gone
        deadline = time.time() + 10
        while time.time() < deadline:
            os.killpg(driver[0], 0)
            time.sleep(0.2)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the runs' processes in /proc")
def test_kill_stops_a_sweep_in_the_background_its_runs_once_each_and_starts_no_more(tmp_path):
    """``kill`` on a sweep started in the background (SIGINT ignored, as a shell does): the sweep
    stops its running runs (each once, resumable), starts none of the waiting ones, and says how
    to continue."""
    from edison.sweep import run_folder

    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "edison.cli", "sweep", "--task", "tetris", "--methods", "edison", "--seeds", "3",
           "--jobs", "2", "--steps", "10000000", "--out", str(out), *TINY[:-1]]
    runs = [run_folder(out, "edison", seed) for seed in range(3)]
    rc, stdout, stderr = signalled(cmd, lambda: all(list_checkpoints(r) for r in runs[:2]),  # no run outlives it
                                   lambda proc: os.kill(proc.pid, signal.SIGTERM), leftovers=str(out),
                                   env=dict(os.environ, PYTHONPATH=SRC),
                                   preexec_fn=as_in_a_background_job)
    assert rc == 130, (stdout, stderr)
    assert "interrupted: stopping 2 running runs" in stdout, stdout
    assert stderr.strip().splitlines()[-1] == "edison: interrupted; run the same sweep command to continue it", stderr
    assert not runs[2].exists(), "the waiting run never started"
    for r in runs[:2]:
        log = (r.parent / f"{r.name}.log").read_text()
        assert log.count("edison: interrupted; continue with `edison train --resume") == 1, log
        assert not (r / "summary.json").exists()


# -- 7, 8, 9. checkpoints --------------------------------------------------------------------------------
def test_checkpoint_with_other_python_objects_is_not_loaded(run, capsys):
    newest = list_checkpoints(run)[-1]
    state = torch.load(newest, weights_only=True)
    state["extra"] = fractions.Fraction(1, 3)  # unpickling it would run code edison does not know
    torch.save(state, newest)
    msg = one_error(capsys, main(["eval", str(run)]))
    assert str(newest) in msg and "not loaded" in msg and "weights_only" not in msg


def test_checkpoint_of_another_network_names_the_parameter(made_run, tmp_path):
    import edison.tasks  # noqa: F401
    from edison.core.checkpoint import CheckpointError
    from edison.core.task import make_task
    from edison import training

    with pytest.raises(CheckpointError) as info:
        training.resume(made_run, task=make_task("tetris", height=12))  # a board of another size
    msg = str(info.value)
    assert "\n" not in msg and "shape" in msg and "another network" in msg
    assert "'" in msg  # the parameter, by name


def test_missing_checkpoint_does_not_exist(run, capsys):
    missing = run / "missing.pt"
    for command in (["eval", str(run)], ["train", "--resume", str(run)]):
        msg = one_error(capsys, main([*command, "--checkpoint", str(missing)]))
        assert "does not exist" in msg and str(missing) in msg and "corrupt" not in msg


# -- 10. eval --episodes -------------------------------------------------------------------------------
@pytest.mark.parametrize("n", ["-1", "0"])
def test_eval_episodes_must_be_positive(run, capsys, n):
    msg = one_error(capsys, main(["eval", str(run), "--episodes", n]))
    assert "--episodes" in msg and ">= 1" in msg and "num_envs" not in msg


# -- 11. a checkpoint of another config names the keys ---------------------------------------------------
def test_different_config_names_the_keys_and_values(run, capsys):
    cfg = json.loads((run / "config.json").read_text())
    cfg["gamma"], cfg["top_k"] = 0.5, 1
    (run / "config.json").write_text(json.dumps(cfg))
    msg = one_error(capsys, main(["train", "--resume", str(run)]))
    assert "gamma" in msg and "0.5" in msg and "0.99" in msg and "top_k" in msg


# -- 12. --resume with other flags; --resume R --steps N ---------------------------------------------------
@pytest.mark.parametrize("flags,needle", [
    (["--seed", "4"], "--seed"), (["--set", "gamma=0.5"], "--set"), (["--method", "exploit"], "--method"),
    (["--task-arg", "width=6"], "--task-arg"), (["--p", "0.5"], "--p"), (["--workers", "2"], "--workers"),
    (["--task", "tetris"], "--task"), (["--out", "x"], "--out"), (["--design", "d.json"], "--design"),
])
def test_resume_refuses_flags_that_cannot_change(run, capsys, flags, needle):
    before = (run / "metrics.csv").read_text()
    msg = one_error(capsys, main(["train", "--resume", str(run), *flags, "--quiet"]))
    assert needle in msg and "config.json" in msg
    assert (run / "metrics.csv").read_text() == before


def test_checkpoint_without_resume_is_refused(tmp_path, capsys):
    out = tmp_path / "new"
    msg = one_error(capsys, main(["train", "--task", "tetris", "--checkpoint", "c.pt", "--out", str(out), *TINY]))
    assert "--checkpoint" in msg and "--resume" in msg
    assert not out.exists()


def test_resume_with_fewer_steps_than_done_is_refused(run, capsys):
    before = (run / "metrics.csv").read_text()
    msg = one_error(capsys, main(["train", "--resume", str(run), "--steps", "600", "--quiet"]))
    assert "--steps 600" in msg and "already" in msg
    assert (run / "metrics.csv").read_text() == before


def test_resume_with_more_steps_extends_the_run_exactly(tmp_path, capsys):
    short, long = tmp_path / "short", tmp_path / "long"
    assert main(["train", "--task", "tetris", "--seed", "1", "--steps", "1000", "--out", str(short), *TINY]) == 0
    done = rows(short)
    assert main(["train", "--resume", str(short), "--steps", "2000", "--quiet"]) == 0
    assert json.loads((short / "config.json").read_text())["steps"] == 2000
    assert main(["train", "--task", "tetris", "--seed", "1", "--steps", "2000", "--out", str(long), *TINY]) == 0
    extended = rows(short)
    assert extended[:len(done)] == done and len(extended) > len(done)
    assert [r["iteration"] for r in extended] == [str(i) for i in range(1, len(extended) + 1)]
    # every iteration is evaluated and checkpointed here (eval_every=1, checkpoint_every=1), so the
    # shorter run's last iteration is no different from the same iteration of the longer run
    assert extended == rows(long)
    summary = json.loads(capsys.readouterr().out.split("\n}\n")[-2] + "\n}")
    assert summary["env_steps"] >= 2000
    assert json.loads((short / "summary.json").read_text())["env_steps"] == int(extended[-1]["env_steps"])


def test_an_extended_run_differs_from_one_run_only_by_the_shorter_runs_final_evaluation(tmp_path, capsys):
    every3 = [*TINY, "--set", "eval_every=3"]
    short, long = tmp_path / "short", tmp_path / "long"
    assert main(["train", "--task", "tetris", "--seed", "1", "--steps", "1000", "--out", str(short), *every3]) == 0
    last = len(rows(short))
    assert last % 3 != 0  # the shorter run's final evaluation is one the longer run does not make
    assert main(["train", "--resume", str(short), "--steps", "2000", "--quiet"]) == 0
    assert main(["train", "--task", "tetris", "--seed", "1", "--steps", "2000", "--out", str(long), *every3]) == 0
    capsys.readouterr()
    a, b = rows(short), rows(long)
    evals = [k for k in a[0] if k.startswith("eval_") or k in ("top1_return", "topk_mean")]
    assert a[last - 1]["eval_return"] != "" and b[last - 1]["eval_return"] == ""
    assert [{k: v for k, v in r.items() if k not in evals} for r in a] == \
        [{k: v for k, v in r.items() if k not in evals} for r in b]
    assert a[:last - 1] + a[last:] == b[:last - 1] + b[last:]


# -- 13. the Python API ---------------------------------------------------------------------------------
def test_api_train_refuses_a_folder_with_another_run(made_run, tmp_path):
    from edison.config import Config
    from edison.core.runfolder import FolderError
    from edison.training import train

    other = tmp_path / "other"
    shutil.copytree(made_run, other)
    before = rows(other)
    cfg = Config.from_json(json.loads((other / "config.json").read_text()))
    cfg.seed = 9
    with pytest.raises(FolderError, match="already exists"):
        train(cfg, other)
    assert rows(other) == before


def test_api_accepts_method_fixed_with_p():
    from edison.config import Config, ConfigError, resolve

    cfg = resolve({}, {"task": "tetris", "method": "fixed:0.5"})
    assert (cfg.method, cfg.p, cfg.label) == ("fixed", 0.5, "fixed:0.5")
    assert Config.build({"method": "fixed:0.25"}).p == 0.25
    with pytest.raises(ConfigError, match="disagree"):
        Config.build({"method": "fixed:0.25", "p": 0.5})
    with pytest.raises(ConfigError, match=r"p must be in \[0, 1\]"):
        Config.build({"method": "fixed:2"})
    with pytest.raises(ConfigError, match="fixed:0.5"):
        Config.build({"method": "fixed"})


# -- 14. show writes only its own files ------------------------------------------------------------------
def test_show_deletes_nothing_it_did_not_write(run, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    keep = {"design_7.png": b"my picture", "best.gif": b"my gif", "best.mp4": b"my film", "notes.txt": b"x"}
    for name, data in keep.items():
        (out / name).write_bytes(data)
    assert main(["show", str(run), "--out", str(out), "--top", "2", "--frames", "0"]) == 0
    capsys.readouterr()
    for name in ("design_7.png", "notes.txt", "best.gif", "best.mp4"):  # frames 0: no animation written
        assert (out / name).read_bytes() == keep[name]
    assert (out / "design_1.png").is_file() and (out / "design_2.png").is_file()
    assert not [p for p in out.iterdir() if ".tmp" in p.name]
    # a second, smaller show replaces its own files and removes its own stale ones, no others
    assert main(["show", str(run), "--out", str(out), "--top", "1", "--frames", "3"]) == 0
    capsys.readouterr()
    assert (out / "design_1.png").is_file() and not (out / "design_2.png").exists()
    assert (out / "design_7.png").read_bytes() == keep["design_7.png"]
    assert (out / "best.gif").read_bytes()[:3] == b"GIF"  # the user's best.gif was replaced: show wrote one


# -- a failing worker: one line, its traceback in train.log --------------------------------------------------
def test_a_failing_worker_is_one_line_and_its_traceback_goes_to_the_log(tmp_path, capsys, worker_failing_task):
    out = tmp_path / "run"
    msg = one_error(capsys, main(["train", "--task", worker_failing_task, "--workers", "2",
                                  "--steps", "1000", "--out", str(out), *TINY]), code=1)
    assert "could not start: RuntimeError: no env in a worker" in msg and str(out / "train.log") in msg
    log = (out / "train.log").read_text()
    assert "Traceback" in log and "no env in a worker" in log


# -- command-line syntax --------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,needle", [
    (["train", "--task", "tetris", "--bogus", "1"], "--bogus"),
    (["train", "--task", "tetris", "--steps", "many"], "--steps"),
    (["eval"], "dir"),
    (["nonsense"], "nonsense"),
])
def test_bad_command_line_syntax_is_one_line(capsys, argv, needle):
    with pytest.raises(SystemExit) as info:
        main(argv)
    msg = one_error(capsys, info.value.code)
    assert needle in msg and "--help" in msg
