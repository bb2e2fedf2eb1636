#!/usr/bin/env bash
# The IDM fine-tuned on the planner's frames, at scale, on the GPU machine (BUILD.md section 5).
#
#   PLANNER="--workdir runs/gpu" bash experiments/gpu_redrawn_idm.sh BUDGET_S [ROOT]
#
# Stages, each skipped when its output is complete, so a second command on the warm
# machine continues where the first stopped (ROOT default runs/redrawn):
#   1. EPISODES fresh oracle demos (seen split, seed 11, every 4th frame);
#   2. the demos redrawn by the planner (PLANNER: "--pretrained" or "--workdir W") from
#      the levels LEVELS (0 keeps a quarter of them rendered, so the tip stays fine);
#   3. idm.py:redrawn fine-tuned from the shipped IDM for STEPS updates of batch 256,
#      the last HOLD (256) demos held out;
#   4. the readout of the shipped and the fine-tuned IDM on the held-out demos, as rendered
#      and as redrawn;
#   5. the fine-tuned IDM exported ($OUT/idm_redrawn.tar.gz, the shipped folder layout);
#   6. evaluations on the main job's scenes and sampling (seed 100, EVAL_EPISODES = 400 per
#      split, batch 100: run 5's table, whose shipped IDM read at 0.5) with the fine-tuned IDM
#      at thresholds 0.5 and 0.98, then with the shipped IDM at 0.98 and 0.5.
# A stage starts only if BUDGET_S leaves it its expected time. Logs and results come
# back under $OUT (stages.log, readout.json, idm_redrawn.tar.gz, eval.tar.gz).
set -uo pipefail
BUDGET=${1:?seconds}; ROOT=${2:-runs/redrawn}
PLANNER=${PLANNER:---pretrained}; EPISODES=${EPISODES:-4096}; STEPS=${STEPS:-2000}
LEVELS=${LEVELS:-0,0.3,0.5,0.7}; EVAL_EPISODES=${EVAL_EPISODES:-400}; HOLD=${HOLD:-256}
# batch sizes (a CPU dry run sets them small): demos, redraw, fine-tune, evaluation
GEN_BATCH=${GEN_BATCH:-512}; REDRAW_BATCH=${REDRAW_BATCH:-256}; FT_BATCH=${FT_BATCH:-256}
EVAL_BATCH=${EVAL_BATCH:-100}
# PIPELINE=0 skips stages 1-5; EVALS lists the evaluations IDM:THRESHOLD in order, IDM one of
# redrawn (the fine-tune), shipped, other (OTHER_IDM, an IDM folder), closed (the shipped
# IDM, replanning every 5 plan actions, on the first half of the scenes), gW (the shipped IDM,
# the planner sampled at coarse guidance W instead of 1, on the same scenes)
PIPELINE=${PIPELINE:-1}; EVALS=${EVALS:-redrawn:0.5 redrawn:0.98 shipped:0.98 shipped:0.5}
OTHER_IDM=${OTHER_IDM:-}
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT" "$ROOT/logs"
T0=$(date +%s)
. "$(dirname "$0")/gpu_wheels.sh"
export PYTHONUNBUFFERED=1
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/runs/jax_cache}
LOG=$OUT/stages.log
left() { echo $(( BUDGET - ($(date +%s) - T0) )); }
# stage NAME NEED_S DONE_FILE -- command...: runs the command when DONE_FILE is absent and
# at least NEED_S seconds are left; the command is stopped at the budget
stage() {
  local name=$1 need=$2 done=$3; shift 4
  if [ -e "$done" ]; then echo "$name: done before" | tee -a "$LOG"; return 0; fi
  if [ "$(left)" -lt "$need" ]; then echo "$name: skipped, $(left) s left < $need" | tee -a "$LOG"; return 1; fi
  local t=$(date +%s)
  timeout "$(left)" "$@" > "$ROOT/logs/$name.log" 2>&1
  local rc=$?
  echo "$name: rc $rc in $(( $(date +%s) - t )) s" | tee -a "$LOG"
  tail -3 "$ROOT/logs/$name.log" >> "$LOG"
  pack
  return $rc
}
# what comes back (at most 8 files under $OUT): stages.log, readout.json, idm_redrawn.tar.gz and
# eval.tar.gz (the evaluations' tables and a GIF each, the stage logs), refreshed after every stage
pack() {
  ( cd "$ROOT" && tar czf "$OUT/eval.tar.gz.tmp" --ignore-failed-read eval_*/results.json \
      eval_*/report.md eval_*/*_00.gif readout.json redrawn/manifest.json idm/metrics.jsonl logs \
      2>/dev/null; mv "$OUT/eval.tar.gz.tmp" "$OUT/eval.tar.gz" )
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a "$LOG"
SKIP=$(( EPISODES - HOLD ))
# the fine-tune counts its updates from the shipped IDM's step
START=$(python3 -c "import json; print(json.load(open('pretrained/paint_place/idm/params.json'))['step'])")
# the demos' programs (physics, IK, rendering) compile with autotuning off, as the main job's
if [ "$PIPELINE" = 1 ]; then
stage demos 60 "$ROOT/demos/manifest.json" -- env XLA_FLAGS=--xla_gpu_autotune_level=0 python3 -m experiments.generate_data --task paint_place \
  --split seen --episodes "$EPISODES" --out "$ROOT/demos" --batch "$GEN_BATCH" --seed 11 --frame_stride 4 \
  --episodes_per_shard 1024 --no_progress &&
stage redraw 90 "$ROOT/redrawn/manifest.json" -- python3 -m experiments.denoise_demos $PLANNER \
  --data "$ROOT/demos" --out "$ROOT/redrawn" --batch "$REDRAW_BATCH" --t_start "$LEVELS" \
  --episodes_per_shard 1024 --num_steps 16 --tsr_num_steps 8 --guidance_coarse 1 --guidance_tsr 0 \
  --no_progress &&
stage finetune 90 "$ROOT/idm.done" -- bash -c "python3 -m experiments.train \
  --config experiments/configs/idm.py:redrawn --workdir $ROOT/idm --config.data.dir=$ROOT/redrawn \
  --config.train.batch_size=$FT_BATCH --config.train.num_steps=$(( START + STEPS )) \
  --config.data.holdout=$HOLD --config.optim.ema_decay=0.995 --config.train.checkpoint_every=500 \
  --config.train.log_every=100 && touch $ROOT/idm.done" &&
stage export 30 "$ROOT/idm_export/params.json" -- python3 -m experiments.export_pretrained \
  --model_run "$ROOT/idm" --out "$ROOT/idm_export" &&
tar czf "$OUT/idm_redrawn.tar.gz" -C "$ROOT" idm_export
stage readout 40 "$ROOT/readout.json" -- python3 -m experiments.idm_readout \
  --idm "pretrained/paint_place/idm,$ROOT/idm_export" --data "$ROOT/demos,$ROOT/redrawn" \
  --skip "$SKIP" --episodes "$HOLD" --thresholds 0.5,0.98 --batch 512 --out "$ROOT/readout.json"
cp "$ROOT/readout.json" "$OUT/" 2>/dev/null
fi
# the evaluation's sampling: the main job's (run 5's) settings
EVAL="--seed 100 --episodes $EVAL_EPISODES --batch $EVAL_BATCH --num_steps 16 --tsr_num_steps 8 \
  --guidance_coarse 1 --guidance_tsr 0 --videos 2"
for spec in $EVALS; do
  idm=${spec%%:*}; t=${spec##*:}
  name=eval_${idm}_t$t; dir=$ROOT/$name
  case $idm in
    redrawn) args="--idm_dir $ROOT/idm_export"; [ -e "$ROOT/idm_export/params.json" ] || continue ;;
    other) args="--idm_dir $OTHER_IDM" ;;
    closed) args="--replan_every 5 --episodes $(( EVAL_EPISODES / 2 ))" ;;
    g[0-9]*) args="--guidance_coarse ${idm#g}" ;;
    *) args="" ;;
  esac
  stage "$name" 100 "$dir/results.json" -- python3 -m experiments.evaluate $PLANNER $EVAL $args \
    --suction_threshold "$t" --out "$dir"
done
pack
echo "total $(( $(date +%s) - T0 )) s" | tee -a "$LOG"
ls -la "$OUT"
