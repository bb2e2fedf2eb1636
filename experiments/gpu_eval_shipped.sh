#!/usr/bin/env bash
# The shipped weights (pretrained/paint_place) evaluated at scale on the GPU machine, one
# evaluation after another, each under what is left of BUDGET_S:
#
#   bash experiments/gpu_eval_shipped.sh BUDGET_S NAME:ARGS [NAME:ARGS ...]
#   e.g. bash experiments/gpu_eval_shipped.sh 560 "g3:--episodes 400 --guidance_coarse 3" \
#          "closed:--episodes 200 --replan_every 5"
#
# Every evaluation is `python -m experiments.evaluate --pretrained --seed 100 --batch 100 ARGS`
# (seed 100: the scenes of the shipped table), written to runs/shipped_eval/NAME; they share one
# persistent compilation cache. A standalone evaluation compiles its programs itself (more than
# 2 minutes on an H100): give each the time. $OUT gets NAME.log for each and evals.tar.gz
# (results.json, report.md and the GIFs of each).
set -uo pipefail
BUDGET=${1:?seconds}; shift
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" runs/shipped_eval
. "$(dirname "$0")/gpu_wheels.sh"
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/runs/shipped_eval/.jax_cache}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.log"
T0=$(date +%s)
for spec in "$@"; do
  NAME=${spec%%:*}; ARGS=${spec#*:}
  LEFT=$(( BUDGET - ($(date +%s) - T0) ))
  [ "$LEFT" -lt 30 ] && { echo "[gpu_eval_shipped] $NAME: no time left" | tee -a "$OUT/$NAME.log"; continue; }
  echo "[gpu_eval_shipped] $NAME: $ARGS (under ${LEFT} s)" | tee "$OUT/$NAME.log"
  S=$(date +%s)
  # shellcheck disable=SC2086
  timeout "$LEFT" python3 -m experiments.evaluate --pretrained --seed 100 --batch 100 $ARGS \
    --out "runs/shipped_eval/$NAME" >> "$OUT/$NAME.log" 2>&1
  echo "[gpu_eval_shipped] $NAME: exit $? after $(( $(date +%s) - S )) s" | tee -a "$OUT/$NAME.log"
done
( cd runs/shipped_eval && tar czf "$OUT/evals.tar.gz" --exclude=.jax_cache --exclude='*.npz' . )
ls -la "$OUT"
