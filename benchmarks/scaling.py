"""Scaling on one machine: training env-steps/s with local 1 worker, local 2 workers and Ray 2
workers, measured in one run on the same task and settings; then the wall time of one small sweep
run locally and on Ray.

    python benchmarks/scaling.py --task locomotion2d --iterations 3 --set batch_size=8000
    python benchmarks/scaling.py --ray-address 127.0.0.1:6379 ...   # an existing cluster

Without ``--ray-address`` a local Ray cluster is started for the measurement (``ray start --head``
on 127.0.0.1 with a fresh auth token) and stopped at the end. Iterations are sample + PPO update
(no evaluation); medians over iterations after a warm-up one.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import edison.tasks  # noqa: F401
from edison.config import resolve
from edison.core.task import make_task
from edison import training
from throughput import timed_iterations  # benchmarks/ is the script's folder


def measure(task_name: str, overrides: list[str], workers: int, backend: str, iterations: int,
            address: str | None) -> dict[str, float]:
    task = make_task(task_name)
    cfg = resolve(task.train_defaults, {"task": task_name, "steps": 10**9, "workers": workers}, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        tr = training.start(cfg, tmp, task=task, backend=backend, ray_address=address)
        try:
            timed_iterations(tr, 1)  # warms up (worker start, model cache)
            samples, trains, _, _ = timed_iterations(tr, iterations)
        finally:
            tr.close()
    return {"sampling_env_steps_per_s": float(np.median(samples)), "train_env_steps_per_s": float(np.median(trains))}


def start_cluster(tmp: Path) -> tuple[str, dict]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_worker_niceness="0")  # Ray starts workers at nice 15
    ray_bin = str(Path(sys.executable).with_name("ray"))
    subprocess.run([ray_bin, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                    "--num-cpus", str(os.cpu_count() or 2), "--include-dashboard", "false",
                    "--disable-usage-stats", "--temp-dir", str(tmp)], check=True, env=env, capture_output=True)
    return f"127.0.0.1:{port}", env


def sweep_wall(args, backend: str, address: str | None, out: Path) -> float:
    cmd = [sys.executable, "-m", "edison.cli", "sweep", "--task", args.sweep_task, "--methods", "edison,transform2act",
           "--seeds", "2", "--steps", str(args.sweep_steps), "--out", str(out), "--backend", backend]
    if address:
        cmd += ["--ray-address", address]
    for o in args.set:
        if args.sweep_task == args.task:
            cmd += ["--set", o]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="locomotion2d")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--sweep-task", default="tetris")
    ap.add_argument("--sweep-steps", type=int, default=20000)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="edison-scaling-"))
    address, env = (args.ray_address, None) if args.ray_address else start_cluster(tmp / "ray")
    try:
        rows = {}
        for label, workers, backend in [("local 1 worker", 1, "local"), ("local 2 workers", 2, "local"),
                                        ("ray 2 workers", 2, "ray")]:
            rows[label] = measure(args.task, args.set, workers, backend, args.iterations, address)
            print(f"{label:<16} sampling {rows[label]['sampling_env_steps_per_s']:8.0f}  "
                  f"training {rows[label]['train_env_steps_per_s']:8.0f} env-steps/s", flush=True)
        base = rows["local 1 worker"]["train_env_steps_per_s"]
        for label, r in rows.items():
            r["train_over_local_1"] = r["train_env_steps_per_s"] / base
            r["sampling_over_local_1"] = r["sampling_env_steps_per_s"] / rows["local 1 worker"]["sampling_env_steps_per_s"]
        sweeps = {b: sweep_wall(args, b, address if b == "ray" else None, tmp / f"sweep-{b}") for b in ("local", "ray")}
        print(f"sweep {args.sweep_task} 2 methods x 2 seeds x {args.sweep_steps} steps: local {sweeps['local']:.0f} s, "
              f"ray {sweeps['ray']:.0f} s (ray/local {sweeps['ray'] / sweeps['local']:.2f})")
        for label, r in rows.items():
            print(f"{label:<16} training x{r['train_over_local_1']:.2f}, sampling x{r['sampling_over_local_1']:.2f} "
                  "of local 1 worker")
        out = {"task": args.task, "overrides": args.set, "training": rows,
               "sweep": {"task": args.sweep_task, "steps": args.sweep_steps, "local_s": sweeps["local"],
                         "ray_s": sweeps["ray"]}}
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    finally:
        if env is not None:
            subprocess.run([str(Path(sys.executable).with_name("ray")), "stop", "--force"], env=env,
                           capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
