"""The experiment runner: grid expansion, resume skipping finished runs, reports over partial grids."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from edison.experiments import Arm, Cell, Experiment, compare, core_groups, grid, is_finished, \
    run_experiment, write_experiment_report

ROOT = Path(__file__).resolve().parents[1]


def _paper():
    spec = importlib.util.spec_from_file_location("paper_benchmark", ROOT / "benchmarks" / "paper.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_grid_expands_every_task_arm_seed_in_order():
    a, b = Arm("edison", "edison"), Arm("abl", "edison", ("reeval_every=0",))
    cells = grid(["tetris", "pattern"], [a, b], 2, {"tetris": 100, "pattern": 200}, {"pattern": {"size": 6}})
    assert [c.key for c in cells] == [
        "tetris/edison/seed0", "tetris/edison/seed1", "tetris/abl/seed0", "tetris/abl/seed1",
        "pattern/edison/seed0", "pattern/edison/seed1", "pattern/abl/seed0", "pattern/abl/seed1"]
    assert [c.steps for c in cells] == [100] * 4 + [200] * 4
    assert cells[4].task_args == (("size", 6),) and cells[0].task_args == ()
    args = cells[2].train_args(Path("/nonexistent/run"))
    assert args[args.index("--set") + 1] == "reeval_every=0"
    assert args[args.index("--steps") + 1] == "100"
    with pytest.raises(ValueError, match="differ"):
        grid(["tetris"], [a, Arm("edison", "transform2act")], 1, 10)
    with pytest.raises(ValueError, match="unknown method"):
        Arm("x", "bogus")
    with pytest.raises(ValueError, match="twice"):
        Experiment("e", "E", "", cells + cells[:1])


def test_paper_experiments_cover_the_papers_grids():
    exps = _paper().experiments()
    main = exps["main"]
    assert main.tasks == ["swimmer", "locomotion2d", "locomotion3d", "gapcrosser"]
    assert main.labels("gapcrosser") == ["edison", "fixed:0.5", "transform2act"]
    assert len(main.cells) == 4 * 3 * 3 and {c.steps for c in main.cells} == {2_000_000}
    blocks = exps["blocks"]
    assert blocks.tasks == ["tetris", "pattern"] and len(blocks.cells) == 2 * 4 * 5
    psweep = exps["psweep"]
    assert psweep.labels("tetris")[:11] == [f"fixed:{p / 10:.1f}" for p in range(11)]
    assert psweep.labels("tetris")[-1] == "edison" and len(psweep.cells) == 3 * 12 * 3
    assert psweep.tasks == ["tetris", "pattern", "swimmer"]  # the robot of the paper's Fig. 16b and 18
    abl = exps["ablations"]
    assert abl.tasks == ["tetris", "pattern", "swimmer"]
    noreeval = [c for c in abl.cells if c.label == "no-reevaluation"]
    assert noreeval and all(c.arm.sets == ("reeval_every=0",) for c in noreeval)
    assert {c.arm.method for c in abl.cells if c.label == "no-exploration"} == {"exploit"}
    assert {c.arm.method for c in abl.cells if c.label == "no-exploitation"} == {"transform2act"}
    assert all(c.label == "edison" for c in exps["ptime"].cells) and len(exps["ptime"].cells) == 4 * 3
    small = _paper().experiments(seeds=1, steps=1000, tasks=["tetris"])["blocks"]
    assert small.tasks == ["tetris"] and len(small.cells) == 4 and {c.steps for c in small.cells} == {1000}


def test_report_command_names_the_grid_and_no_paths_of_this_machine(tmp_path):
    import argparse

    paper = _paper()
    ns = argparse.Namespace(experiment="ablations", seeds=None, steps=None, tasks="tetris,pattern", methods=None,
                            results=paper.RESULTS / "ablations")
    # --tasks and --methods pick what to train, not what the report covers; --scratch, --jobs and
    # --commit change no result: never quoted
    assert paper.grid_command(ns, ns.results) == "python benchmarks/paper.py ablations"
    ns.seeds, ns.methods, ns.results = 2, "edison", paper.RESULTS / "elsewhere"
    assert paper.grid_command(ns, ns.results) == ("python benchmarks/paper.py ablations --seeds 2 "
                                                  "--results benchmarks/results/paper/elsewhere")
    ns.results = tmp_path / "r"  # outside the repository: as given
    assert paper.grid_command(ns, ns.results).endswith(f"--results {tmp_path / 'r'}")


def test_runner_skips_finished_runs_and_reports_partial_grids(tmp_path):
    results, scratch = tmp_path / "results", tmp_path / "scratch"
    arm, other = Arm("transform2act", "transform2act"), Arm("edison", "edison")
    first = Cell("tetris", arm, 0, 2000)
    exp1 = Experiment("t", "T", "one run", (first,))
    log: list[str] = []
    assert run_experiment(exp1, results, scratch, jobs=1, log=log.append) == []
    done = first.result_dir(results)
    assert is_finished(first, results)
    assert (done / "metrics.csv").is_file() and (done / "designs" / "best_1.json").is_file()
    assert not (done / "checkpoints").exists(), "artifacts only, no checkpoints"
    assert (first.scratch_dir(scratch) / "checkpoints").is_dir()
    stamp = (done / "summary.json").stat().st_mtime_ns
    summary = json.loads((done / "summary.json").read_text())

    # The grid grows: the finished run is skipped, the new one runs.
    second = Cell("tetris", other, 0, 2000)
    exp2 = Experiment("t", "T", "two runs", (first, second), reference="transform2act")
    log.clear()
    assert run_experiment(exp2, results, scratch, jobs=2, log=log.append, progress_every=0.2,
                          learner_device="cpu") == []
    assert json.loads((second.scratch_dir(scratch) / "config.json").read_text())["learner_device"] == "cpu"
    assert "2 runs, 1 finished, 1 to go" in log[0]
    assert [line for line in log[1:] if "tetris/transform2act" in line] == []
    # While it trains, the runner says how far the running run is (its own metrics.csv).
    progress = [line for line in log if line.startswith("progress: ")]
    assert progress, log
    shown = [int(line.split("tetris/edison/seed0 ")[1].split("/")[0].replace(",", "")) for line in progress]
    assert shown == sorted(shown) and 0 <= shown[0] and shown[-1] <= 2000
    assert all("/2,000; " in line and " env steps to go, " in line for line in progress)
    assert (done / "summary.json").stat().st_mtime_ns == stamp
    assert json.loads((done / "summary.json").read_text()) == summary
    assert is_finished(second, results)
    log.clear()
    run_experiment(exp2, results, scratch, jobs=2, log=log.append)
    assert "2 finished, 0 to go" in log[0] and len(log) == 1

    # A report over a partial grid: one more arm that has not run.
    missing = Cell("tetris", Arm("exploit", "exploit"), 0, 2000)
    exp3 = Experiment("t", "Tiny", "three runs", (first, second, missing), reference="transform2act")
    report = write_experiment_report(exp3, results, "python benchmarks/paper.py tiny").read_text()
    assert report.splitlines()[2:3] == ["```"] and "python benchmarks/paper.py tiny" in report
    assert "3 runs, 2 finished" in report
    both = [json.loads((c.result_dir(results) / "summary.json").read_text()) for c in (first, second)]
    hours = sum(r["wall_s"] for r in both) / 3600
    assert (f"Finished so far: {sum(r['env_steps'] for r in both):,} env steps and "
            f"{sum(r['reeval_steps'] for r in both):,} control steps of buffer re-evaluation, {hours:.1f} hours") in report
    # A finished grid's report does not say "so far".
    full = write_experiment_report(exp2, results, "python benchmarks/paper.py tiny", per_task_reports=False,
                                   out=tmp_path / "full").read_text()
    assert "2 runs, 2 finished" in full and "All runs: " in full and "so far" not in full
    row = {line.split("|")[1].strip(): line for line in report.splitlines() if line.startswith("| ")}
    assert "| 0/1 |" in row["exploit"] and "| 1/1 |" in row["edison"]
    assert "too few seeds" in row["edison"] and "reference" in row["transform2act"]
    final = f"{summary['eval_return']:.3g}" if abs(summary["eval_return"]) < 10 else f"{summary['eval_return']:.1f}"
    assert final in row["transform2act"]
    assert (results / "tetris" / "report.md").is_file() and (results / "tetris" / "eval_return.png").is_file()

    # The same folder with other settings is refused, not mixed into the report.
    with pytest.raises(ValueError, match="different run"):
        is_finished(Cell("tetris", arm, 0, 3000), results)

    # A run trained before a later setting existed (its config.json lacks the key) trained as the
    # setting's older value says, so it is not today's run of the cell; it is one of a cell asking
    # for that older value.
    cfg = json.loads((done / "config.json").read_text())
    assert cfg.pop("reeval_deterministic") is False
    (done / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="reeval_deterministic: True there, False here"):
        is_finished(first, results)
    assert is_finished(Cell("tetris", Arm("transform2act", "transform2act", ("reeval_deterministic=true",)), 0, 2000),
                       results)


def test_progress_line_counts_each_runs_own_steps_and_the_grid_left(tmp_path):
    from edison.launch import progress_line

    def metrics(cell, *steps):
        folder = cell.scratch_dir(tmp_path)
        folder.mkdir(parents=True)
        (folder / "metrics.csv").write_text("iteration,env_steps\n" + "".join(f"{i},{s}\n" for i, s in enumerate(steps)))

    a, b, c = (Cell("tetris", Arm(m, m), 0, 3000) for m in ("edison", "transform2act", "exploit"))
    waiting_fresh = Cell("pattern", Arm("edison", "edison"), 1, 2000)
    metrics(a, 400, 1400)  # resumed at 400, 1000 steps in 10 s: 100 steps/s
    metrics(b, 1000)  # no step since it started: no rate yet
    metrics(c, 500)  # waiting, interrupted earlier at 500 of its 3000
    line = progress_line({a.run_ref(tmp_path): (100.0, 400), b.run_ref(tmp_path): (105.0, 1000)},
                         [c.run_ref(tmp_path), waiting_fresh.run_ref(tmp_path)], now=110.0)
    # left: 1600 + 2000 (running) + 2500 + 2000 (waiting) = 8100 steps at 100 steps/s
    assert line == ("progress: tetris/edison/seed0 1,400/3,000, tetris/transform2act/seed0 1,000/3,000; "
                    "8,100 env steps to go, about 1m21s at the current rate")
    line = progress_line({b.run_ref(tmp_path): (105.0, 1000)}, [], now=110.0)
    assert line.endswith("; 2,000 env steps to go, time left not known yet")
    # a folder being written, or without metrics yet, counts as no steps
    (b.scratch_dir(tmp_path) / "metrics.csv").write_text("iteration,env_steps\n0,")
    assert progress_line({b.run_ref(tmp_path): (105.0, 0)}, [], now=110.0).startswith("progress: tetris/transform2act/seed0 0/3,000;")


def test_an_interrupted_run_resumes_from_its_folder(tmp_path):
    cell = Cell("tetris", Arm("edison", "edison"), 3, 500)
    folder = cell.scratch_dir(tmp_path)
    assert "--resume" not in cell.train_args(folder)
    # where the update runs goes to a new run and a resumed one alike
    assert cell.train_args(folder, "cuda") == cell.train_args(folder) + ["--set", "learner_device=cuda"]
    folder.mkdir(parents=True)
    (folder / "config.json").write_text("{}")
    assert cell.train_args(folder) == ["--resume", str(folder), "--quiet"]
    assert cell.train_args(folder, "cpu") == ["--resume", str(folder), "--quiet", "--set", "learner_device=cpu"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_grid_asked_to_update_on_a_missing_gpu_says_so_before_it_starts(tmp_path, capsys):
    paper = _paper()
    with pytest.raises(SystemExit) as e:
        paper.main(["blocks", "--learner-device", "cuda", "--results", str(tmp_path / "r"),
                    "--scratch", str(tmp_path / "s")])
    assert e.value.code == 2
    assert "--learner-device cuda needs a CUDA GPU" in capsys.readouterr().err
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()


def test_compare_calls_a_difference_within_the_spread_no_difference():
    assert compare([10, 12], [1, 2]) == "better"
    assert compare([1, 2], [10, 12]) == "worse"
    assert compare([10, 14], [11, 13]) == "no difference"
    assert compare([10], [1, 2]) == "too few seeds"


def test_a_run_another_grid_has_finished_is_copied_not_retrained(tmp_path):
    arm = Arm("edison", "edison")
    done_cell = Cell("tetris", arm, 0, 1500)
    first = Experiment("first", "First", "", (done_cell,))
    first_results = tmp_path / "first"
    assert run_experiment(first, first_results, tmp_path / "scratch1", jobs=1, log=lambda m: None) == []
    # another grid: the same run under another label, a run with an override (not the same), a new seed
    same = Cell("tetris", Arm("with-bandit", "edison"), 0, 1500)
    other_sets = Cell("tetris", Arm("no-reevaluation", "edison", ("reeval_every=0",)), 0, 1500)
    longer = Cell("tetris", arm, 0, 1600)
    second = Experiment("second", "Second", "", (same, other_sets, longer))
    results, scratch = tmp_path / "second", tmp_path / "scratch2"
    log: list[str] = []
    assert run_experiment(second, results, scratch, jobs=1, log=log.append, shared=[(first, first_results)]) == []
    assert any("tetris/with-bandit/seed0: the same run as first/tetris/runs/edison/seed0, copied" in m for m in log)
    src, dst = done_cell.result_dir(first_results), same.result_dir(results)
    assert (dst / "metrics.csv").read_bytes() == (src / "metrics.csv").read_bytes()
    assert not same.scratch_dir(scratch).exists(), "copied, not trained"
    assert other_sets.scratch_dir(scratch).is_dir() and longer.scratch_dir(scratch).is_dir()
    assert json.loads((longer.result_dir(results) / "config.json").read_text())["steps"] == 1600
    reeval = json.loads((other_sets.result_dir(results) / "config.json").read_text())["reeval_every"]
    assert reeval == 0


def test_a_dry_run_tells_the_runs_to_copy_from_the_runs_to_train(tmp_path, capsys):
    # The main comparison's committed Swimmer edison seed 0 is also the p sweep's.
    committed = ROOT / "benchmarks" / "results" / "paper" / "main" / "swimmer" / "runs" / "edison" / "seed0"
    shutil.copytree(committed, tmp_path / "main" / "swimmer" / "runs" / "edison" / "seed0")
    assert _paper().main(["psweep", "--tasks", "swimmer", "--dry-run", "--results", str(tmp_path / "psweep"),
                          "--scratch", str(tmp_path / "s")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "to copy   swimmer/edison/seed0  2,000,000 steps  (the same run as main/swimmer/runs/edison/seed0)" in lines
    assert sum(line.startswith("to run    swimmer/") for line in lines) == 12 * 3 - 1
    assert lines[-1] == "36 runs, 72,000,000 env steps: 1 to copy, 35 to run (70,000,000 env steps to train)"
    assert not (tmp_path / "psweep").exists() and not (tmp_path / "s").exists()


def test_training_part_of_a_grid_keeps_the_other_parts_in_its_report(tmp_path, capsys):
    # A committed Swimmer run of the main comparison; its report is then rebuilt by a command
    # that trains (here: lists nothing to train, --report-only) another task and method alone.
    committed = ROOT / "benchmarks" / "results" / "paper" / "main" / "swimmer" / "runs" / "edison" / "seed0"
    results = tmp_path / "main"
    shutil.copytree(committed, results / "swimmer" / "runs" / "edison" / "seed0")
    summary = json.loads((committed / "summary.json").read_text())
    assert _paper().main(["main", "--tasks", "gapcrosser", "--methods", "transform2act", "--report-only",
                          "--results", str(results), "--scratch", str(tmp_path / "s")]) == 0
    report = (results / "report.md").read_text()
    assert f"python benchmarks/paper.py main --results {results}" in report and "--tasks" not in report
    assert "Grid: 36 runs, 1 finished." in report
    assert "## swimmer" in report and (results / "swimmer" / "report.md").is_file()
    assert f"| edison | 1/3 | {summary['eval_return']:.3g} ± 0 |" in report
    assert "| fixed:0.5 | 0/3 |" in report  # every method of the grid, finished or not


def test_p_sweep_report_draws_the_fixed_p_runs_against_p_beside_the_bandit(tmp_path):
    cells = tuple(Cell("tetris", Arm(m, m), 0, 1000) for m in ("fixed:0.2", "fixed:0.8", "edison"))
    exp = Experiment("sweep", "Sweep", "", cells, reference="edison", p_sweep=True)
    results = tmp_path / "results"
    assert run_experiment(exp, results, tmp_path / "scratch", jobs=2, log=lambda m: None) == []
    report = write_experiment_report(exp, results, "python benchmarks/paper.py sweep").read_text()
    for col in ("eval_return", "top1_return"):
        assert f"![tetris {col} against p](tetris_{col}_vs_p.png)" in report
        assert (results / f"tetris_{col}_vs_p.png").stat().st_size > 10_000
    # without fixed-p runs finished there is nothing to draw against p
    only_bandit = Experiment("sweep", "Sweep", "", cells[2:], reference="edison", p_sweep=True)
    other = tmp_path / "other"
    shutil.copytree(cells[2].result_dir(results), cells[2].result_dir(other))
    report = write_experiment_report(only_bandit, other, "python benchmarks/paper.py sweep").read_text()
    assert "against p](" not in report and not list(other.glob("*_vs_p.png"))


def test_report_skips_a_task_without_finished_runs_and_its_stale_report(tmp_path):
    cells = (Cell("tetris", Arm("edison", "edison"), 0, 1000), Cell("pattern", Arm("edison", "edison"), 0, 1000))
    exp = Experiment("t", "Two tasks", "nothing finished yet", cells)
    (tmp_path / "tetris" / "runs" / "edison").mkdir(parents=True)  # left empty when runs moved away
    (tmp_path / "tetris" / "report.md").write_text("# an older grid's report\n")
    report = write_experiment_report(exp, tmp_path, "python benchmarks/paper.py t").read_text()
    assert "2 runs, 0 finished" in report
    assert "tetris/report.md" not in report and "pattern/report.md" not in report
    assert (tmp_path / "tetris" / "report.md").read_text() == "# an older grid's report\n"


def test_core_groups_split_the_cores_into_disjoint_shares():
    assert core_groups([0, 1], 2) == [(0,), (1,)]
    assert core_groups(range(16), 2) == [tuple(range(8)), tuple(range(8, 16))]
    assert core_groups([4, 0, 2, 1, 3], 3) == [(0, 1), (2, 3), (4,)]
    assert core_groups([0], 2) is None
    with pytest.raises(ValueError):
        core_groups([0, 1], 0)


def test_runs_going_at_once_size_their_auto_threads_to_their_own_cores(tmp_path):
    arm = Arm("edison", "edison", ("torch_threads=auto",))
    cells = (Cell("tetris", arm, 0, 600), Cell("tetris", arm, 1, 600))
    log: list[str] = []
    assert run_experiment(Experiment("t", "T", "", cells), tmp_path / "r", tmp_path / "s", jobs=2,
                          log=log.append) == []
    cores = sorted(os.sched_getaffinity(0))
    groups = core_groups(cores, 2)
    threads = {json.loads((c.result_dir(tmp_path / "r") / "config.json").read_text())["torch_threads"] for c in cells}
    if groups is None:  # one core: nothing to split
        assert threads == {len(cores)}
    else:
        assert threads <= {len(g) for g in groups} and max(threads) < len(cores)
        assert any(line.startswith("cores per run: ") for line in log)


_GRID_SCRIPT = """
import sys
from pathlib import Path
from edison.experiments import Arm, Cell, Experiment, run_experiment
arm = Arm("edison", "edison", ("batch_size=256", "num_envs=4", "eval_every=1000", "checkpoint_every=1"))
cells = tuple(Cell("tetris", arm, seed, 10**7) for seed in range(3))
try:
    run_experiment(Experiment("t", "T", "", cells), Path(sys.argv[1]), Path(sys.argv[2]), jobs=2,
                   log=lambda line: print(line, flush=True))
except KeyboardInterrupt:
    print("grid interrupted", flush=True)
    sys.exit(130)
"""


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the runs' processes in /proc")
def test_ctrl_c_stops_the_grids_running_runs_once_each_and_starts_no_more(tmp_path):
    """A Ctrl-C at the terminal (SIGINT to the runner's process group) interrupts each running run
    once (it stops, resumable from its last checkpoint) and starts none of the runs still waiting."""
    import signal
    import sys

    from interrupt import as_in_a_terminal, signalled

    from edison.core.checkpoint import list_checkpoints

    results, scratch = tmp_path / "results", tmp_path / "scratch"
    arm = Arm("edison", "edison", ("batch_size=256", "num_envs=4", "eval_every=1000", "checkpoint_every=1"))
    cells = [Cell("tetris", arm, seed, 10**7) for seed in range(3)]
    rc, out, err = signalled([sys.executable, "-c", _GRID_SCRIPT, str(results), str(scratch)],
                             lambda: all(list_checkpoints(c.scratch_dir(scratch)) for c in cells[:2]),
                             # what the terminal sends: the runs are in groups of their own
                             lambda runner: os.killpg(runner.pid, signal.SIGINT),
                             leftovers=str(scratch),  # no run goes on training after the grid stopped
                             preexec_fn=as_in_a_terminal)
    assert rc == 130, out + err
    assert "interrupted: stopping 2 running runs" in out and out.rstrip().endswith("grid interrupted"), out
    assert not cells[2].scratch_dir(scratch).exists(), "the waiting run never started"
    for c in cells[:2]:
        folder = c.scratch_dir(scratch)
        log = (folder.parent / f"seed{c.seed}.log").read_text()
        assert log.count("edison: interrupted; continue with `edison train --resume") == 1, log
        assert c.train_args(folder)[0] == "--resume" and list_checkpoints(folder)
        assert not (folder / "summary.json").exists() and not c.result_dir(results).exists()
