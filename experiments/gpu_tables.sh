#!/usr/bin/env bash
# Rows of Table 1, 2 or 3 on the GPU machine, each under BUDGET_S (with --parallel the baseline rows
# run at once, so that their part of the command takes about BUDGET_S), resumable on a warm machine:
#
#   bash experiments/gpu_tables.sh TABLE BUDGET_S [WORKDIR] [-- TABLES ARGS]
#   e.g. bash experiments/gpu_tables.sh 1 540 runs/tables -- --config gpu --unipi runs/gpu \
#          --data runs/gpu/data --parallel --evaluate_paused
#
# Installs the carried wheels (.whl/, BUILD.md section 4), samples nvidia-smi every 5 s, runs
# `python -m experiments.tables --table TABLE --workdir WORKDIR --time_budget BUDGET_S ARGS`
# (each row stops training in time to evaluate; a rerun on the warm machine continues), then
# packs into $OUT: tables.log, gpu.log and tables.tar.gz (the table's markdown, JSON and plot,
# each row's log, row.json, metrics.jsonl, results and GIFs; no checkpoints). With EXPORT_COMMIT
# set, a UniPi row that has a report is then exported (experiments.export_pretrained: bf16
# weights, provenance: that commit, the card) and comes back as $OUT/pretrained.tar.part-* (15 MiB
# pieces; `cat` them into tar), a folder named EXPORT_NAME (default table<N>_unipi).
set -uo pipefail
T_CALL=$(date +%s)
TABLE=${1:?table}; BUDGET=${2:?seconds}; WORKDIR=${3:-runs/tables}
shift 2; [ $# -gt 0 ] && [ "$1" != "--" ] && shift
[ "${1:-}" = "--" ] && shift
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" "$WORKDIR"
. "$(dirname "$0")/gpu_wheels.sh"
# CALL_S: the call's own wall limit (the device's 600 s, or less): the Python command is stopped
# (SIGTERM, which stops its child processes; SIGKILL 10 s later) 30 s before it, so that what it
# wrote is still packed into $OUT. Unset: no limit.
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.log"
nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used --format=csv,noheader -l 5 \
  >> "$OUT/gpu.log" 2>&1 &
SMI=$!
STOP=()
if [ -n "${CALL_S:-}" ]; then
  STOP=(timeout --kill-after=10 $(( CALL_S - 30 - ($(date +%s) - T_CALL) )))
  [ "${STOP[2]}" -ge 1 ] || { echo "CALL_S=$CALL_S: no time left for the command"; kill "$SMI"; exit 124; }
fi
"${STOP[@]}" python3 -m experiments.tables --table "$TABLE" --workdir "$WORKDIR" --time_budget "$BUDGET" "$@" \
  2>&1 | tee "$OUT/tables.log"
RC=${PIPESTATUS[0]}
kill "$SMI" 2>/dev/null
ROW="$WORKDIR/table$TABLE/unipi"; NAME=${EXPORT_NAME:-table${TABLE}_unipi}
if [ -n "${EXPORT_COMMIT:-}" ] && [ -e "$ROW/report.json" ]; then
  rm -rf "/tmp/pretrained/$NAME"
  python3 -m experiments.export_pretrained --workdir "$ROW" --out "/tmp/pretrained/$NAME" \
    --commit "$EXPORT_COMMIT" --card "$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)" \
    --command "bash experiments/gpu_tables.sh $TABLE $BUDGET $WORKDIR -- $*" > "$OUT/export.log" 2>&1 \
    && tar cf - -C /tmp/pretrained "$NAME" | split -b 15m - "$OUT/pretrained.tar.part-"
fi
# plain files only (a bare `-name "table1*"` matched the folder table1/ and tar took all of it,
# checkpoints included: 2.2 GB), none over 3 MB
( cd "$WORKDIR" && find . \( -path ./.jax_cache -o -path ./data \) -prune -o -type f -size -3M \
    \( -name "table$TABLE*" -o -name '*.log' -o -name row.json -o -name metrics.jsonl \
    -o -name results.json -o -name report.md -o -name report.json -o -name '*.gif' \) -print \
    | grep -v '/policy/.*\.gif$' \
    | tar czf "$OUT/tables.tar.gz" --no-recursion --ignore-failed-read -T - 2>/dev/null )
ls -la "$OUT"
exit "$RC"
