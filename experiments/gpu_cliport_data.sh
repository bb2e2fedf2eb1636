#!/usr/bin/env bash
# The CLIPort suite's generation throughput on the GPU machine, in one command under BUDGET_S:
#
#   bash experiments/gpu_cliport_data.sh BUDGET_S [EPISODES]      e.g. bash experiments/gpu_cliport_data.sh 560
#
# First the renderer alone on the largest scene (packing-seen-google-objects-seq, 288 traced geoms:
# the loop at unroll 1, 4 and 8; compile seconds and frames/s), then EPISODES (default 200000) demos
# of the 11 training tasks through the CLI at 48x64, every 4th frame stored, the tasks' programs
# compiled in 11 processes, each task written as soon as its program is ready (the lines "[mixed] TASK:
# program ready at S s"; the summary's tasks give program_ready_s and written_s; its
# "seconds" and "episodes_per_s" the whole), then the dataset is deleted (the disk is 64 GB).
# $OUT gets gpu.log (nvidia-smi every 5 s), render.jsonl, generate.log (progress.log: with the
# progress bars) and summary.json. RENDER_BENCH=0 skips the renderer.
set -uo pipefail
BUDGET=${1:?seconds}; EPISODES=${2:-200000}
OUT=${OUT:-/tmp/out}; DATA=${DATA:-/tmp/cliport_train}; mkdir -p "$OUT"
. "$(dirname "$0")/gpu_wheels.sh"
export PYTHONUNBUFFERED=1 XLA_FLAGS=${XLA_FLAGS:---xla_gpu_autotune_level=0}
T0=$(date +%s)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.log"
nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used --format=csv,noheader -l 5 \
  >> "$OUT/gpu.log" 2>&1 &
SMI=$!
if [ "${RENDER_BENCH:-1}" != 0 ]; then
  echo "=== render_bench ($(date -u +%H:%M:%S))"
  XLA_PYTHON_CLIENT_PREALLOCATE=false timeout 150 python3 -m unipi_jax.envs.render_bench \
    --env packing-seen-google-objects-seq --batch 4096 --method loop --unroll 1 4 8 --shadows 1 \
    --iters 5 2>&1 | grep '^{' | tee "$OUT/render.jsonl"
fi
LEFT=$(( BUDGET - ($(date +%s) - T0) - 15 ))
echo "=== generate_data, $EPISODES episodes, under $LEFT s ($(date -u +%H:%M:%S))"
rm -rf "$DATA"
timeout "$LEFT" python3 -m experiments.generate_data --suite cliport_train --vocab_tasks cliport_test \
  --episodes "$EPISODES" --out "$DATA" --batch 4096 --frame_stride 4 --writers 12 \
  --compile_processes 11 2>&1 | tr '\r' '\n' | grep -v -e 'import warp' -e 'import mujoco_warp' \
  | tee "$OUT/progress.log" | grep -v '%|' | tee "$OUT/generate.log" | tail -n 20
RC=${PIPESTATUS[0]}
python3 - "$DATA" "$OUT/summary.json" <<'EOF'
import json, os, sys
path = os.path.join(sys.argv[1], "manifest.json")
m = json.load(open(path)) if os.path.exists(path) else {}
keep = {k: m.get(k) for k in ("complete", "episodes", "num_shards", "success_rate")}
keep["tasks"] = {t: {k: v.get(k) for k in ("episodes", "success_rate")}
                 for t, v in (m.get("tasks") or {}).items()}
json.dump(keep, open(sys.argv[2], "w"), indent=1)
print(json.dumps(keep)[:2000])
EOF
du -sh "$DATA" 2>/dev/null; rm -rf "$DATA"
kill "$SMI" 2>/dev/null
echo "=== exit $RC after $(( $(date +%s) - T0 )) s"
exit "$RC"
