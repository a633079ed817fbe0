#!/usr/bin/env bash
# C3PO on every body and on the paper's four datasets (ChronoGEM, random walk, RND, SMM), at CPU scale, every
# stage resumable (a finished stage is skipped; a training cut off resumes from its checkpoint, replay
# included): run it again after an interruption.
#
#   bash studies/c3po_bodies_campaign.sh STAGE...       # stages run in the order given
#   sets:BODY        the random walk's, RND's and SMM's goal sets at ChronoGEM's budget (N = 2^14, K N T =
#                    8.4M env steps each; `chronogem compare --methods random,rnd,smm --seeds 1`; SETS_N and SETS_T
#                    make them smaller) into
#                    OUT/sets_BODY (goals/METHOD_seed0.npz, their entropies in table.md)
#   train:BODY:SET   c3po train on BODY with SET's goals (chronogem, random, rnd or smm) for STEPS env steps
#                    (default 5M) with the CPU defaults (c3po.CPU_DEFAULTS) and OPTIONS: OUT/BODY_SET
#   crossval:BODY    every OUT/BODY_* policy on every set's held-out goals (c3po evaluate, 3 seeds, the sets'
#                    entropies on the joint coordinates of the whole goal files): OUT/crossval_BODY
#
# ChronoGEM's sets are the committed GPU ones (N = 2^14): hopper's explore_scale_hopper_gpu_tempered_goals.npz,
# walker2d's explore_scale_walker2d_gpu_default_goals.npz, ant's explore_scale_ant_gpu_tempered_goals.npz;
# CHRONOGEM_GOALS_BODY=FILE names another. The random walk's hopper set is
# benchmarks/results/random_walk_hopper_goals.npz (N = 2^14, T = 128) unless OUT/sets_hopper holds one.
# OUT defaults to runs/c3po_bodies (git-ignored).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/c3po_bodies}
STEPS=${STEPS:-5000000}
OPTIONS=${OPTIONS:-}
R=benchmarks/results
mkdir -p "$OUT"
log() { echo "[$(date +%T)] $*"; }

chronogem_goals() {  # chronogem_goals BODY: ChronoGEM's N = 2^14 set of BODY
  local var="CHRONOGEM_GOALS_$1"
  if [ -n "${!var:-}" ]; then echo "${!var}"; return; fi
  case "$1" in
    hopper) echo "$R/explore_scale_hopper_gpu_tempered_goals.npz" ;;
    walker2d) echo "$R/explore_scale_walker2d_gpu_default_goals.npz" ;;
    ant) echo "$R/explore_scale_ant_gpu_tempered_goals.npz" ;;
    *) echo "no ChronoGEM set of $1 at N = 2^14: set CHRONOGEM_GOALS_$1" >&2; return 2 ;;
  esac
}

goals_of() {  # goals_of BODY SET: the goal file
  local body=$1 set=$2
  case "$set" in
    chronogem) chronogem_goals "$body" ;;
    random|rnd|smm)
      local made="$OUT/sets_$body/goals/${set}_seed0.npz"
      if [ "$set" = random ] && [ "$body" = hopper ] && [ ! -f "$made" ]; then echo "$R/random_walk_hopper_goals.npz"
      else echo "$made"; fi ;;
    *) echo "unknown set $set (chronogem, random, rnd, smm)" >&2; return 2 ;;
  esac
}

stage_sets() {  # the baselines' sets at ChronoGEM's budget (resumable: compare continues its folder)
  local body=$1 methods=${SET_METHODS:-random,rnd,smm}
  log "sets $body: $methods"
  python -m chronogem.cli compare --env "$body" --methods "$methods" --seeds 1 --num-states "${SETS_N:-16384}" \
      --branching 4 --horizon "${SETS_T:-128}" --no-progress --out "$OUT/sets_$body" >> "$OUT/sets_$body.log" 2>&1
}

stage_train() {  # c3po train, resumed from its checkpoint when there is one
  local body=$1 set=$2 dir="$OUT/$1_$2" resume=() goals
  goals=$(goals_of "$body" "$set")
  [ -f "$goals" ] || { echo "no goal file $goals (run the stage sets:$body first)" >&2; return 2; }
  if [ -f "$dir/done" ]; then log "train $body $set: done"; return; fi
  [ -f "$dir/checkpoint.pt" ] && resume=(--resume) || { [ -d "$dir" ] && resume=(--overwrite); }
  log "train $body $set: $STEPS env steps on $goals${resume:+ (${resume[*]})}"
  # shellcheck disable=SC2086
  python -m c3po.cli train --env "$body" --goals "$goals" --out "$dir" --steps "$STEPS" --no-progress \
      --no-tensorboard "${resume[@]}" $OPTIONS >> "$OUT/$1_$2.log" 2>&1
  touch "$dir/done"
}

stage_crossval() {  # every trained policy of BODY on every set of BODY
  local body=$1 policies=() sets=() set
  for set in chronogem random rnd smm; do
    [ -f "$OUT/${body}_$set/policy.pt" ] && policies+=("$set=$OUT/${body}_$set")
    [ -f "$(goals_of "$body" "$set")" ] && sets+=("$set=$(goals_of "$body" "$set")")
  done
  log "crossval $body: policies ${policies[*]}; sets ${sets[*]}"
  python -m c3po.cli evaluate --env "$body" --policies "$(IFS=,; echo "${policies[*]}")" \
      --eval-goals "$(IFS=,; echo "${sets[*]}")" --entropy-of file --entropy-on coordinates \
      --out "$OUT/crossval_$body" --overwrite > "$OUT/crossval_$body.log" 2>&1
}

[ $# -gt 0 ] || { echo "usage: $0 STAGE... (sets:BODY, train:BODY:SET, crossval:BODY)" >&2; exit 2; }
for stage in "$@"; do
  IFS=: read -r kind a b <<< "$stage"
  case "$kind" in
    sets) stage_sets "$a" ;;
    train) stage_train "$a" "$b" ;;
    crossval) stage_crossval "$a" ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done
log "done: $*"
