#!/usr/bin/env bash
# Throughput with the PPO update on a GPU: update alone, sampling and end-to-end training for
# locomotion2d and locomotion3d with 1, 4 and 15 rollout workers, learner_device=cuda.
#
# Written for one machine with one H100/H200 and 16 cores; the whole script stays within 8
# minutes (each measurement is cut at PER_RUN_S seconds). Output: one JSON per measurement, all
# of them in summary.json, and summary.md (a markdown table), in $GPU_THROUGHPUT_OUT
# (default benchmarks/results/gpu_throughput).
#
#     bash benchmarks/gpu_throughput.sh
#     GPU_THROUGHPUT_SMOKE=1 bash benchmarks/gpu_throughput.sh   # tiny sizes, learner on the CPU: checks the script
#
# PYTHON picks the interpreter (default .venv/bin/python, else python3).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3 )}
OUT=${GPU_THROUGHPUT_OUT:-benchmarks/results/gpu_throughput}

if [ "${GPU_THROUGHPUT_SMOKE:-0}" = 1 ]; then
    DEVICE=cpu; WORKERS="1 2"; ITER=1; RAW=300; PER_RUN_S=300; REPEATS=1
    SIZES=(--set batch_size=400 --set minibatch=100 --set epochs=1 --set num_envs=4 --set restart_min=1
           --set task.max_episode_steps=30 --set torch_threads=1)
    OUT=${GPU_THROUGHPUT_OUT:-/tmp/edison-gpu-throughput-smoke}
else
    DEVICE=cuda; WORKERS="1 4 15"; ITER=3; RAW=20000; PER_RUN_S=75; REPEATS=3
    # the reference PPO settings (10 epochs of 2048) on batches of 10 000 steps; the driver's
    # torch threads are this machine's cores ("auto"), which the CPU parts of the update use
    SIZES=(--set batch_size=10000 --set torch_threads=auto)
fi
mkdir -p "$OUT"
start=$SECONDS
for task in locomotion2d locomotion3d; do
    for w in $WORKERS; do
        name="${task}_w${w}"
        echo "== $name (learner $DEVICE; $((SECONDS - start)) s so far)"
        if timeout --kill-after=5 "$PER_RUN_S" "$PY" benchmarks/throughput.py --task "$task" --iterations "$ITER" \
                --raw-steps "$RAW" --update-repeats "$REPEATS" --set "workers=$w" --set "learner_device=$DEVICE" \
                "${SIZES[@]}" --json "$OUT/$name.json" > "$OUT/$name.log" 2>&1; then
            tail -n 8 "$OUT/$name.log"
        else
            echo "   failed or cut at ${PER_RUN_S}s: see $OUT/$name.log"; tail -n 3 "$OUT/$name.log" || true
            rm -f "$OUT/$name.json"
        fi
    done
done

"$PY" - "$OUT" "$WORKERS" <<'PYEOF'
import json, pathlib, sys
out, workers = pathlib.Path(sys.argv[1]), sys.argv[2].split()
rows = {}
for task in ("locomotion2d", "locomotion3d"):
    for w in workers:
        f = out / f"{task}_w{w}.json"
        rows[f"{task}_w{w}"] = json.loads(f.read_text()) if f.is_file() else None
(out / "summary.json").write_text(json.dumps(rows, indent=2) + "\n")
cols = [("raw", "raw_env_steps_per_s", "{:.3g}"), ("sampling", "sampling_env_steps_per_s", "{:.3g}"),
        ("end-to-end", "train_env_steps_per_s", "{:.3g}"), ("update alone", "update_env_steps_per_s", "{:.3g}"),
        ("update GFLOP/s", "update_gflop_per_s", "{:.1f}"), ("MFLOP/step", "update_gflop_per_env_step", None),
        ("matmul peak GFLOP/s", "matmul_peak_gflop_per_s", "{:.0f}"), ("update/peak", "update_over_peak", "{:.2f}"),
        ("limit", "limit_env_steps_per_s", "{:.3g}"), ("train/limit", "train_over_limit", "{:.2f}"),
        ("sampling share", "sampling_share_of_training", "{:.2f}")]
lines = ["| run | learner | " + " | ".join(c[0] for c in cols) + " |", "|---" * (len(cols) + 2) + "|"]
for name, r in rows.items():
    if r is None:
        lines.append(f"| {name} | (failed or cut) |" + " |" * len(cols))
        continue
    cells = [f"{r[k] * 1000:.1f}" if fmt is None else fmt.format(r[k]) for _, k, fmt in cols]
    lines.append(f"| {name} | {r['learner_device']} | " + " | ".join(cells) + " |")
text = "env-steps/s unless named; batch %s, %s torch threads\n\n" % (
    next((r["batch_size"] for r in rows.values() if r), "?"), next((r["torch_threads"] for r in rows.values() if r), "?"))
(out / "summary.md").write_text(text + "\n".join(lines) + "\n")
print(text + "\n".join(lines))
PYEOF
echo "done in $((SECONDS - start)) s: $OUT/summary.json, $OUT/summary.md"
