#!/usr/bin/env bash
# One GPU call's worth of benchmark jobs, run one after another (never concurrently: jobs sharing the GPU
# ran past their limits), each under its own time limit so that a slow job cannot eat the next ones.
# Results go to $OUT (the device tool's output folder) or ./gpu_out.
#
#   bash benchmarks/gpu_batch.sh STAGE [STAGE...]   # stages run in the order given
#   bash benchmarks/gpu_batch.sh throughput      # env_throughput (BODIES="hopper walker2d" to pick bodies)
#   bash benchmarks/gpu_batch.sh bodies          # ChronoGEM walker2d, halfcheetah, humanoid (with goal sets)
#   bash benchmarks/gpu_batch.sh density         # density speed on ant rollouts, selection study
#   bash benchmarks/gpu_batch.sh c3po            # SAC/C3PO update rates, eager vs compiled
set -u
OUT=${OUT:-gpu_out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
job() {  # job SECONDS NAME COMMAND...: run with a limit, log to $OUT/NAME.log, report the exit status
    local limit=$1 name=$2; shift 2
    echo "[$(date +%T)] $name (limit ${limit}s)"
    timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
    echo "[$(date +%T)] $name rc=$?"
}
E="python benchmarks/explore_scale.py --raw-steps 0 --save-goals --out $OUT --tag gpu_tempered"
[ $# -gt 0 ] || { echo "usage: $0 throughput|bodies|density|c3po ..." >&2; exit 2; }
for stage in "$@"; do
case "$stage" in
  throughput) job 560 env_throughput python benchmarks/env_throughput.py --no-ablation --out "$OUT" \
                --bodies ${BODIES:-hopper walker2d halfcheetah ant humanoid} --log2-batches 10 14 17 19 ${THROUGHPUT_ARGS:-} ;;
  bodies)
    job 180 walker2d $E --env walker2d --num-states 16384
    job 180 halfcheetah $E --env halfcheetah --num-states 16384
    job 200 humanoid $E --env humanoid --num-states 2048 ;;
  density)
    job 240 density_speed python benchmarks/density_speed.py --out "$OUT" --variants "nflows eager" "zuko compiled"
    job 300 density_selection python benchmarks/density_selection.py --batch-size 2048 --out "$OUT" ;;
  c3po) job 560 c3po_speed python benchmarks/c3po_speed.py --out "$OUT" ;;
  *) echo "unknown stage $stage: use throughput|bodies|density|c3po" >&2; exit 2 ;;
esac
done
ls -la "$OUT"
