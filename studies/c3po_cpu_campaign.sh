#!/usr/bin/env bash
# C3PO at CPU scale, every stage resumable (a stage whose output is complete is skipped; a training cut off
# resumes from its checkpoint, replay included): run it again after an interruption.
#
#   bash studies/c3po_cpu_campaign.sh [STAGE...]     # default: every stage, in this order
#   train         hopper on ChronoGEM's goals and on the random walk's (N = 2^14 each), STEPS env steps each
#                 (default 5M), with the CPU defaults (c3po.CPU_DEFAULTS: the learning options the CPU A/Bs
#                 kept, docs/c3po.md) and OPTIONS; into OUT/hopper_chronogem and OUT/hopper_random_walk
#   crossval      both policies on both goal sets' held-out goals (c3po evaluate, 3 seeds; the sets' entropies on
#                 the joint coordinates, of the whole goal files): OUT/crossval
#   imitation     both policies imitating the CPU-trained expert of benchmarks/results/imitate_hopper_cpu, 3 env
#                 seeds, per policy: OUT/imitation
#   render        the ChronoGEM-trained policy reaching 8 held-out goals: OUT/render
#   maze          ChronoGEM on the maze (chronogem explore, the CPU defaults, no ancestry), then C3PO on its
#                 goals for MAZE_STEPS (default 1M) into OUT/maze_chronogem, its evaluation (OUT/maze_eval)
#                 and where it reaches, by room (studies/c3po_maze_reach.py: OUT/maze_reach)
#
# OUT defaults to runs/c3po_cpu (git-ignored); benchmarks/results/c3po_cpu/ holds the committed copy.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/c3po_cpu}
STEPS=${STEPS:-5000000}
MAZE_STEPS=${MAZE_STEPS:-1000000}
OPTIONS=${OPTIONS:-}
HG=benchmarks/results/explore_scale_hopper_gpu_tempered_goals.npz   # ChronoGEM, N = 2^14 (H200)
RG=benchmarks/results/random_walk_hopper_goals.npz                  # random walk, N = 2^14, T = 128
EXPERT=benchmarks/results/imitate_hopper_cpu/expert                 # SAC on the forward reward, 300k steps, CPU
mkdir -p "$OUT"
log() { echo "[$(date +%T)] $*"; }

train() {  # train NAME GOALS ENV STEPS OPTIONS...: c3po train, resumed from its checkpoint when there is one
  local name=$1 goals=$2 env=$3 steps=$4; shift 4
  local dir=$OUT/$name resume=()
  if [ -f "$dir/done" ]; then log "$name: done"; return; fi
  [ -f "$dir/checkpoint.pt" ] && resume=(--resume) || { [ -d "$dir" ] && resume=(--overwrite); }
  log "$name: training ($steps env steps${resume:+, ${resume[*]}})"
  python -m c3po.cli train --env "$env" --goals "$goals" --out "$dir" --steps "$steps" --no-progress \
      --no-tensorboard "${resume[@]}" "$@" >> "$OUT/$name.log" 2>&1
  touch "$dir/done"
}

stage_train() {
  # shellcheck disable=SC2086
  train hopper_chronogem "$HG" hopper "$STEPS" $OPTIONS
  # shellcheck disable=SC2086
  train hopper_random_walk "$RG" hopper "$STEPS" $OPTIONS
}

stage_crossval() {
  [ -f "$OUT/crossval/run.json" ] && { log "crossval: done"; return; }
  log "crossval"
  python -m c3po.cli evaluate --env hopper --policies "chronogem=$OUT/hopper_chronogem,random_walk=$OUT/hopper_random_walk" \
      --eval-goals "chronogem=$HG,random_walk=$RG" --entropy-of file --entropy-on coordinates --out "$OUT/crossval" --overwrite \
      > "$OUT/crossval.log" 2>&1
}

stage_imitation() {
  [ -f "$OUT/imitation/run.json" ] && { log "imitation: done"; return; }
  log "imitation"
  python -m c3po.cli imitate --env hopper --policy "$OUT/hopper_chronogem" --policy "$OUT/hopper_random_walk" \
      --expert "$EXPERT" --seeds 3 --no-video --out "$OUT/imitation" --overwrite > "$OUT/imitation.log" 2>&1
}

stage_render() {
  [ -f "$OUT/render/run.json" ] && { log "render: done"; return; }
  log "render"
  python -m c3po.cli render --env hopper --policy "$OUT/hopper_chronogem" --goals "$HG" --out "$OUT/render" \
      --overwrite > "$OUT/render.log" 2>&1
}

stage_maze() {
  local goals=$OUT/maze_explore/goals.npz
  if [ ! -f "$OUT/maze_explore/run.json" ]; then
    log "maze: chronogem explore"
    python -m chronogem.cli explore --no-ancestry --no-progress --out "$OUT/maze_explore" --overwrite \
        > "$OUT/maze_explore.log" 2>&1
  fi
  # The maze's goals lie up to T = 1000 steps from the start: episodes as long, and a tolerant first eps
  # in its squared units (docs/c3po.md); 1800 training goals of its ~2040 distinct states.
  train maze_chronogem "$goals" maze "$MAZE_STEPS" --episode-length 1000 --initial-eps 400 --num-train-goals 1800
  if [ ! -f "$OUT/maze_eval/run.json" ]; then
    log "maze: evaluate"
    python -m c3po.cli evaluate --env maze --policies "chronogem=$OUT/maze_chronogem" --eval-goals "chronogem=$goals" \
        --out "$OUT/maze_eval" --overwrite > "$OUT/maze_eval.log" 2>&1
  fi
  if [ ! -f "$OUT/maze_reach/reach.json" ]; then
    log "maze: where it reaches"
    python studies/c3po_maze_reach.py --run "$OUT/maze_chronogem" --goals "$goals" --out "$OUT/maze_reach" \
        > "$OUT/maze_reach.log" 2>&1
  fi
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(train crossval imitation render maze)
for s in "${stages[@]}"; do
  case "$s" in
    train|crossval|imitation|render|maze) "stage_$s" ;;
    *) echo "unknown stage $s (train, crossval, imitation, render, maze)" >&2; exit 2 ;;
  esac
done
log "campaign: done (${stages[*]})"
