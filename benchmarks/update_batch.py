"""The PPO update alone on one sampled batch: seconds, matmul GFLOP/s and the share of this
machine's matmul peak, at the given torch thread counts.

The batch is sampled once and saved (``--batch FILE``; a pickle this benchmark writes and reads,
not for files from elsewhere), so that two versions of the code, run one after the other from
their own trees, time the very same update:

    python benchmarks/update_batch.py --batch /tmp/l2d.pkl --sample          # sample and save
    PYTHONPATH=OLD/src python benchmarks/update_batch.py --batch /tmp/l2d.pkl --threads 1 2
    PYTHONPATH=NEW/src python benchmarks/update_batch.py --batch /tmp/l2d.pkl --threads 1 2

FLOPs are the update's matmuls as ``benchmarks/throughput.py`` counts them (sparse ones by their
entries), counted on whole minibatches; the peak is ``benchmarks/matmul_peak.py``'s best rate on
the update's shapes at the same thread count, measured in the same process.
"""

from __future__ import annotations

import argparse
import json
import pickle
import shutil
import sys
import tempfile
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
import edison.tasks  # noqa: E402,F401
from edison import training  # noqa: E402
from edison.config import resolve  # noqa: E402
from edison.core.task import make_task  # noqa: E402
from matmul_peak import update_peak  # noqa: E402
from throughput import update_flops  # noqa: E402


def trainer(task_name: str, threads: int, overrides: list[str], out: Path):
    task = make_task(task_name)
    cfg = resolve(task.train_defaults, {"task": task_name, "steps": 10**9},
                  ["workers=1", f"torch_threads={threads}", *overrides])
    return training.start(cfg, out, task=task)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="locomotion2d")
    ap.add_argument("--batch", required=True, help="the saved batch (written with --sample)")
    ap.add_argument("--sample", action="store_true", help="sample one batch and save it to --batch")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=2, help="timed updates per thread count (the best is kept)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None, help="append the results as one JSON line to this file")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="edison-update-batch-"))
    try:
        if args.sample:
            tr = trainer(args.task, 1, args.set, tmp / "sample")
            batch = tr.sample()
            tr.close()
            with open(args.batch, "wb") as f:
                pickle.dump({"task": args.task, "set": args.set, "batch": batch}, f)
            print(f"sampled {batch.env_steps} env steps into {args.batch}")
            return
        with open(args.batch, "rb") as f:
            saved = pickle.load(f)
        if saved["task"] != args.task:
            sys.exit(f"{args.batch} holds a {saved['task']} batch; run with --task {saved['task']}")
        batch = saved["batch"]
        for threads in args.threads:
            tr = trainer(args.task, threads, saved["set"] + args.set, tmp / f"t{threads}")
            shards, flops = tr.settings.shards, update_flops(tr, batch)
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                tr.update(batch)
                times.append(time.perf_counter() - t0)
            tr.close()
            peak = update_peak()["peak"]
            best = min(times)
            res = {"task": args.task, "env_steps": batch.env_steps, "threads": threads, "shards": shards,
                   "update_s": times, "gflop": flops / 1e9, "gflop_per_s": flops / best / 1e9,
                   "peak_gflop_per_s": peak, "update_over_peak": flops / best / 1e9 / peak}
            print(f"{threads} thread(s), {shards} shard(s): update {', '.join(f'{t:.2f}' for t in times)} s, "
                  f"{res['gflop']:.0f} GFLOP, {res['gflop_per_s']:.1f} GFLOP/s, peak {peak:.1f}, "
                  f"update_over_peak {res['update_over_peak']:.2f}", flush=True)
            if args.json:
                with open(args.json, "a") as f:
                    f.write(json.dumps(res) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
