#!/usr/bin/env bash
# Run the benchmark suites on the GPU machine, one after another, logging to $OUT.
#   bash experiments/gpu_bench.sh SUITE[:ARGS] ...    e.g.  sampler envs:"--batches 1024 4096"
# Installs the carried wheels in .whl/ first (the GPU machine has no network).
set -uo pipefail
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
. "$(dirname "$0")/gpu_wheels.sh"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/runs/jax_cache}
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=${JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS:-0}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
for spec in "$@"; do
  suite=${spec%%:*}; args=""; [ "$spec" != "$suite" ] && args=${spec#*:}
  echo "=== $suite $args ($(date -u +%H:%M:%S))"
  # shellcheck disable=SC2086
  timeout "${SUITE_TIMEOUT:-300}" python3 -m experiments.benchmark "$suite" $args \
    --json "$OUT/$suite.jsonl" > "$OUT/$suite.log" 2>&1
  echo "rc=$?"; tail -n 25 "$OUT/$suite.log"
done
