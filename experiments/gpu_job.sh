#!/usr/bin/env bash
# The main job on the GPU machine, resumable across calls on a warm machine.
#
#   bash experiments/gpu_job.sh CONFIG BUDGET_S [WORKDIR] [-- EXTRA COMMAND]
#
# Installs the carried wheels (.whl/, see BUILD.md section 4), samples nvidia-smi
# every 5 s, runs `python -m experiments.reproduce --config CONFIG --time_budget
# BUDGET_S` in WORKDIR (default runs/gpu), then packs what must outlive the machine
# into $OUT: job.log, gpu.log, and bundle.tar.gz (report, stage records and logs,
# evaluation GIFs, ladder rows and plot, each model's metrics.jsonl (wall_time per row), the success-against-time log and plot of
# experiments.progress; no checkpoints). An EXTRA COMMAND after
# `--` runs beside the job (e.g. an oracle-success measurement); its output goes
# to $OUT/extra.log. With EXPORT_COMMIT set, the trained weights are then exported
# (experiments.export_pretrained, provenance: that commit, this command, the card)
# and come back as $OUT/pretrained.tar.part-* (15 MiB pieces; `cat` them into tar), with the
# workdir's progress.json (which `gpu_more` on a fresh machine continues).
# REPRODUCE_ARGS adds arguments to reproduce (e.g. --evaluate_paused, --config.eval.episodes=64).
set -uo pipefail
T_CALL=$(date +%s)
CONFIG=${1:?config}; BUDGET=${2:?seconds}; WORKDIR=${3:-runs/gpu}
shift 2; [ $# -gt 0 ] && [ "$1" != "--" ] && shift
[ "${1:-}" = "--" ] && shift
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" "$WORKDIR"
. "$(dirname "$0")/gpu_wheels.sh"
# CALL_S: the call's own wall limit (the device's 600 s, or less): the Python command is stopped
# (SIGTERM, which stops its child processes; SIGKILL 10 s later) 30 s before it, so that what it
# wrote is still packed into $OUT. Unset: no limit.
export PYTHONUNBUFFERED=1
# gpu_more continues the shipped run on a fresh machine: so does its success-against-time log
if [ "$CONFIG" = gpu_more ] && [ ! -e "$WORKDIR/progress.json" ] && [ -e pretrained/paint_place/progress.json ]; then
  cp pretrained/paint_place/progress.json "$WORKDIR/progress.json"
fi
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.log"
nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used --format=csv,noheader -l 5 \
  >> "$OUT/gpu.log" 2>&1 &
SMI=$!
if [ $# -gt 0 ]; then
  ( "$@" ) > "$OUT/extra.log" 2>&1 &
  EXTRA=$!
fi
T0=$(date +%s)
STOP=()
if [ -n "${CALL_S:-}" ]; then
  STOP=(timeout --kill-after=10 $(( CALL_S - 30 - ($(date +%s) - T_CALL) )))
  [ "${STOP[2]}" -ge 1 ] || { echo "CALL_S=$CALL_S: no time left for the command"; kill "$SMI"; exit 124; }
fi
"${STOP[@]}" python3 -m experiments.reproduce --workdir "$WORKDIR" --config "$CONFIG" --time_budget "$BUDGET" ${REPRODUCE_ARGS:-} \
  2>&1 | tee "$OUT/job.log"
RC=${PIPESTATUS[0]}
CARD=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)
# success against GPU time: this command's wall time (and its report, when new) into progress.json
python3 -m experiments.progress --workdir "$WORKDIR" --add --wall_s $(( $(date +%s) - T0 )) \
  --card "$CARD" >> "$OUT/job.log" 2>&1
[ -n "${EXTRA:-}" ] && wait "$EXTRA"
kill "$SMI" 2>/dev/null
if [ -n "${EXPORT_COMMIT:-}" ] && [ "$RC" = 0 ]; then
  python3 -m experiments.export_pretrained --workdir "$WORKDIR" --out /tmp/pretrained/paint_place \
    --commit "$EXPORT_COMMIT" --card "$CARD" \
    --command "python -m experiments.reproduce --workdir $WORKDIR --config $CONFIG --time_budget $BUDGET ${REPRODUCE_ARGS:-}" \
    > "$OUT/export.log" 2>&1 \
    && cp "$WORKDIR/progress.json" /tmp/pretrained/paint_place/ \
    && tar cf - -C /tmp/pretrained paint_place | split -b 15m - "$OUT/pretrained.tar.part-"
fi
( cd "$WORKDIR" && tar czf "$OUT/bundle.tar.gz" --ignore-failed-read \
    report.md report.json progress.* stages ./*.log eval_* ladder \
    planner/metrics.jsonl tsr/metrics.jsonl idm/metrics.jsonl 2>/dev/null )
ls -la "$OUT"
exit "$RC"
