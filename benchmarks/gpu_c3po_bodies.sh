#!/usr/bin/env bash
# The cross-validation's training runs on one GPU (issue: C3PO on every body and on the four datasets): the
# random walk's, RND's and SMM's goal sets at ChronoGEM's budget (N = 2^14, K = 4, T = 128) on hopper and
# walker2d, and C3PO on each body's four sets, all started at once by benchmarks/gpu_arms.sh (the arms on a
# set that is still being made wait for its file). Every arm has the same recipe: the GPU's sizes (1024 envs,
# batch 1024, 32 updates per vectorised step, 2^20 replay) with the CPU widths 2 x 256 (a 0.33 MB policy that
# ships), lr 3e-4, bf16, velocities observed, 5M env steps, seed 0.
#
#   bash benchmarks/gpu_c3po_bodies.sh start SECONDS   the sets and the arms, watched for SECONDS
#   bash benchmarks/gpu_arms.sh watch SECONDS          the next calls, on the warm machine
#   bash benchmarks/gpu_arms.sh stop                   SIGINT what still runs, pack with the policies
#
# On the device tool: start with the wheelhouse's install line (benchmarks/gpu_batch.sh's head), carry .whl.
set -euo pipefail
cd "$(dirname "$0")/.."
[ "${1:-}" = start ] || { echo "usage: $0 start SECONDS" >&2; exit 2; }
D=${ARMS_DIR:-/tmp/c3po_arms}
R=benchmarks/results
OPTS="--observe-velocity --precision bf16 --lr 3e-4 --hidden 256,256 --steps ${STEPS:-5000000}"
bash benchmarks/gpu_arms.sh sets hopper:rnd hopper:smm walker2d:random walker2d:rnd walker2d:smm
arms=("w_chronogem:walker2d:$R/explore_scale_walker2d_gpu_default_goals.npz:$OPTS"
      "h_chronogem:hopper:$R/explore_scale_hopper_gpu_tempered_goals.npz:$OPTS"
      "h_random:hopper:$R/random_walk_hopper_goals.npz:$OPTS")
for s in walker2d:random walker2d:rnd walker2d:smm hopper:rnd hopper:smm; do
  IFS=: read -r env method <<< "$s"
  arms+=("${env:0:1}_$method:$env:$D/sets_${env}_$method/goals/${method}_seed0.npz:$OPTS")
done
bash benchmarks/gpu_arms.sh start "${2:-500}" "${arms[@]}"
