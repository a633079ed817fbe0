#!/bin/bash
# The README's maze commands, timed, on core 0 (the other core busy with the seed-1 run and tests)
cd /work/main
export OMP_NUM_THREADS=1
start=$(date +%s)
taskset -c 0 chronogem explore --env-overrides collision=slide --out runs/readme2/explore_slide --no-progress
mid=$(date +%s)
taskset -c 0 c3po train --env maze --goals runs/readme2/explore_slide/goals.npz --out runs/readme2/c3po_maze --steps 6000000 --no-progress
end=$(date +%s)
echo "explore $((mid-start)) s, train $((end-mid)) s, total $((end-start)) s"
