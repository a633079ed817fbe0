#!/usr/bin/env bash
# The cross-validation's training runs on one GPU (issue: C3PO on every body and on the four datasets): the
# random walk's, RND's and SMM's goal sets at ChronoGEM's budget (N = 2^14, K = 4, T = 128) on hopper and
# walker2d, and C3PO on each body's four sets, all started at once by benchmarks/gpu_arms.sh (the arms on a
# set that is still being made wait for its file). Every arm has the same recipe: the GPU's sizes (1024 envs,
# batch 1024, 32 updates per vectorised step, 2^20 replay) with the CPU widths 2 x 256 (a 0.33 MB policy that
# ships), lr 3e-4, bf16, velocities observed, 5M env steps, seed 0.
#
#   bash benchmarks/gpu_c3po_bodies.sh start SECONDS   the sets and the arms, watched for SECONDS
#   bash benchmarks/gpu_c3po_bodies.sh rest SECONDS    what the first hold left: walker2d on RND's and SMM's sets
#                                                      (made here, JAX on the machine's CPU), ChronoGEM's halfcheetah set
#                                                      (made here, as explore_scale_*_gpu_tempered) and C3PO on it
#                                                      and on ant's, beside the forward-reward experts of hopper
#                                                      (two update ratios), walker2d, halfcheetah and ant
#                                                      (`c3po expert`, EXPERT_S seconds of training each), and
#                                                      ChronoGEM sets of hopper and walker2d with a torso prior;
#                                                      walker2d's random-walk set is made again
#   bash benchmarks/gpu_c3po_bodies.sh strong SECONDS  the experts at gymnasium's strength (action_scale=1.0,
#                                                      EXPERT_S seconds each), ChronoGEM's halfcheetah set and C3PO
#                                                      on it and on ant's
#   bash benchmarks/gpu_c3po_bodies.sh walker2d SECONDS  walker2d on RND's and SMM's committed sets (CPU-made)
#   bash benchmarks/gpu_c3po_bodies.sh long SECONDS    the long runs: ChronoGEM's humanoid set at the paper's N = 2^15,
#                                                      K = 64 with its prior (detached), hopper on the random walk's
#                                                      set to 22.4M env steps (the paper-size hopper run's length)
#   bash benchmarks/gpu_c3po_bodies.sh humanoid SECONDS  that humanoid set alone, and C3PO on it once it is written
#   bash benchmarks/gpu_c3po_bodies.sh long2 SECONDS   C3PO on that humanoid set (waits for it) and ant from eps
#                                                      2000 (../c3po_ant_initial_eps_cpu_2026-12-24/), 30M steps each
#   bash benchmarks/gpu_c3po_bodies.sh long3 SECONDS   walker2d on ChronoGEM's walker2d set to 30M env steps, then
#                                                      (alone on the GPU after it) C3PO on the committed humanoid set
#   bash benchmarks/gpu_c3po_bodies.sh cheetah SECONDS ChronoGEM's halfcheetah set at gymnasium's strength
#                                                      (action_scale=1.0, detached) and C3PO on it to 30M env steps
#   bash benchmarks/gpu_arms.sh watch SECONDS          the next calls, on the warm machine
#   bash benchmarks/gpu_arms.sh stop                   SIGINT what still runs, pack with the policies
#
# On the device tool: start with the wheelhouse's install line (benchmarks/gpu_batch.sh's head), carry .whl.
# The tree with benchmarks/results/ is over the tool's 64 MiB: first `bash benchmarks/gpu_carry.sh aside` with
# the goal files the mode reads (walker2d: benchmarks/results/{rnd,smm}_walker2d_goals.npz), `back` after.
set -euo pipefail
cd "$(dirname "$0")/.."
D=${ARMS_DIR:-/tmp/c3po_arms}
R=benchmarks/results
OPTS="--observe-velocity --precision bf16 --lr 3e-4 --hidden 256,256 --steps ${STEPS:-5000000}"
CHEETAH_GOALS=$D/sets_halfcheetah_gpu_tempered/goals/explore_scale_halfcheetah_gpu_tempered_goals.npz
halfcheetah_set() {  # halfcheetah_set [TAG [ENV OVERRIDES]]: ChronoGEM's halfcheetah set, detached, with the
  # settings of hopper's and ant's committed sets; CHEETAH_SET_OPTS (explore_scale options) appended
  local tag=${1:-gpu_tempered}
  mkdir -p "$D/sets_halfcheetah_$tag"
  setsid nohup python benchmarks/explore_scale.py --env halfcheetah --num-states 16384 --raw-steps 0 --save-goals \
      --tag "$tag" --out "$D/sets_halfcheetah_$tag/goals" ${2:+--env-overrides "$2"} \
      --set 'precision="fp32"' min_ess_fraction=0.5 'resampling="multinomial"' ${CHEETAH_SET_OPTS:-} \
      > "$D/sets_halfcheetah_$tag.log" 2>&1 < /dev/null &
}
if [ "${1:-}" = rest ]; then
  halfcheetah_set
  bash benchmarks/gpu_arms.sh sets walker2d:random  # the first hold's, again: its 12 MB file was not kept
  SETS_PLATFORM=cpu bash benchmarks/gpu_arms.sh sets walker2d:rnd walker2d:smm
  for s in hopper:0.7 walker2d:0.8; do  # ChronoGEM with gymnasium's healthy height as a prior: do upright poses survive?
    mkdir -p "$D/sets_${s%%:*}_prior"
    setsid nohup python -m chronogem.cli explore --env "${s%%:*}" --num-states 16384 --branching 4 --horizon 128 \
        --min-torso-height "${s##*:}" --no-ancestry --no-progress --out "$D/sets_${s%%:*}_prior/goals" \
        > "$D/sets_${s%%:*}_prior.log" 2>&1 < /dev/null &
  done
  E="--max-seconds ${EXPERT_S:-1250} --steps 100000000 --log-every 100000 --num-envs 128 --updates-per-step 32"
  bash benchmarks/gpu_arms.sh experts "e_hopper:hopper:$E" "e_walker2d:walker2d:$E" "e_halfcheetah:halfcheetah:$E" \
      "e_ant:ant:$E" "e_hopper_half:hopper:${E/--num-envs 128/--num-envs 64}"
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" \
      "w_rnd:walker2d:$D/sets_walker2d_rnd/goals/rnd_seed0.npz:$OPTS" \
      "w_smm:walker2d:$D/sets_walker2d_smm/goals/smm_seed0.npz:$OPTS" \
      "c_chronogem:halfcheetah:$CHEETAH_GOALS:$OPTS" \
      "a_chronogem:ant:$R/explore_scale_ant_gpu_tempered_goals.npz:$OPTS"
fi
if [ "${1:-}" = strong ]; then  # forward-reward experts at gymnasium's strength; halfcheetah and ant on ChronoGEM's sets
  halfcheetah_set
  E="--env-overrides action_scale=1.0 --max-seconds ${EXPERT_S:-780} --steps 100000000 --log-every 100000 --num-envs 128"
  bash benchmarks/gpu_arms.sh experts "e_hopper:hopper:$E --updates-per-step 32" "e_walker2d:walker2d:$E --updates-per-step 32" \
      "e_halfcheetah:halfcheetah:$E --updates-per-step 32" "e_ant:ant:$E --updates-per-step 32"
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" \
      "c_chronogem:halfcheetah:$CHEETAH_GOALS:$OPTS" \
      "a_chronogem:ant:$R/explore_scale_ant_gpu_tempered_goals.npz:$OPTS"
fi
HUMANOID_GOALS=$D/sets_humanoid_chronogem/goals/goals.npz
humanoid_set() {  # ChronoGEM's humanoid set at the paper's size, detached
  # NSF minibatches of 2^13, not the paper's 2^11: the same one pass over the 2^21 candidates in 256 updates a
  # step (the count of the paper's N = 2^17, K = 4), a quarter of the fit's launches; the rest is the paper's
  # (the env's explorer defaults: N, K, T = 128, the 0.8 torso prior; 2^17 candidates per physics call).
  mkdir -p "$D/sets_humanoid_chronogem"
  setsid nohup python -m chronogem.cli explore --env humanoid --batch-size 8192 --no-ancestry --no-progress \
      --log-every 8 --out "$D/sets_humanoid_chronogem/goals" ${HUMANOID_SET_OPTS:-} \
      > "$D/sets_humanoid_chronogem.log" 2>&1 < /dev/null &
}
# HUMANOID_SET_OPTS (explore options) and HUMANOID_ARM_OPTS (train options) are appended, last one wins: a
# small rehearsal of the humanoid mode on a CPU before a hold
HUMANOID_ARM="u_chronogem:humanoid:$HUMANOID_GOALS:$OPTS --steps 30000000 ${HUMANOID_ARM_OPTS:-}"
if [ "${1:-}" = long ]; then
  humanoid_set
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" \
      "h_random_long:hopper:$R/random_walk_hopper_goals.npz:$OPTS --steps 22400000"
fi
if [ "${1:-}" = humanoid ]; then  # the humanoid set alone on the GPU (about 20 minutes), then C3PO on it
  humanoid_set
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" "$HUMANOID_ARM"
fi
if [ "${1:-}" = long2 ]; then
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" "$HUMANOID_ARM" \
      "a_eps2000:ant:$R/explore_scale_ant_gpu_tempered_goals.npz:$OPTS --steps 30000000 --initial-eps 2000"
fi
if [ "${1:-}" = long3 ]; then  # one arm at a time: walker2d reaches 30M in about 15 minutes alone (3.6e4 env steps/s)
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" \
      "w_chronogem_long:walker2d:$R/explore_scale_walker2d_gpu_default_goals.npz:$OPTS --steps ${WALKER_STEPS:-30000000}" \
      "u_chronogem_long@w_chronogem_long:humanoid:$R/explore_humanoid_gpu_h200_goals.npz:$OPTS --steps 30000000 ${HUMANOID_ARM_OPTS:-}"
fi
if [ "${1:-}" = cheetah ]; then  # halfcheetah at gymnasium's strength: a set that leaves the start, then 30M on it
  halfcheetah_set gpu_strong action_scale=1.0
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" \
      "c_strong_long:halfcheetah:$D/sets_halfcheetah_gpu_strong/goals/explore_scale_halfcheetah_gpu_strong_goals.npz:$OPTS --steps 30000000 ${CHEETAH_ARM_OPTS:-}"
fi
if [ "${1:-}" = walker2d ]; then  # walker2d on RND's and SMM's committed sets: the 4 x 4 cross-validation's last two
  exec bash benchmarks/gpu_arms.sh start "${2:-500}" "w_rnd:walker2d:$R/rnd_walker2d_goals.npz:$OPTS" \
      "w_smm:walker2d:$R/smm_walker2d_goals.npz:$OPTS"
fi
[ "${1:-}" = start ] || { echo "usage: $0 start|rest|strong|walker2d|long|humanoid|long2|long3|cheetah SECONDS" >&2; exit 2; }
bash benchmarks/gpu_arms.sh sets hopper:rnd hopper:smm walker2d:random walker2d:rnd walker2d:smm
arms=("w_chronogem:walker2d:$R/explore_scale_walker2d_gpu_default_goals.npz:$OPTS"
      "h_chronogem:hopper:$R/explore_scale_hopper_gpu_tempered_goals.npz:$OPTS"
      "h_random:hopper:$R/random_walk_hopper_goals.npz:$OPTS")
for s in walker2d:random walker2d:rnd walker2d:smm hopper:rnd hopper:smm; do
  IFS=: read -r env method <<< "$s"
  arms+=("${env:0:1}_$method:$env:$D/sets_${env}_$method/goals/${method}_seed0.npz:$OPTS")
done
bash benchmarks/gpu_arms.sh start "${2:-500}" "${arms[@]}"
