#!/usr/bin/env bash
# GPU benchmark jobs as stages, run one after another (jobs sharing the GPU and its host's CPUs run past
# their limits), each under its own time limit so that a slow job cannot eat the next ones. Results go to $OUT (the device tool's output folder) or ./gpu_out, packed at the end into one
# tarball in 4 MB parts, results.tgz.partNN (the device tool returns a limited number of files per call,
# none above a few MB): reassemble with `cat results.tgz.part* | tar xz -C runs/gpu`.
#
#   bash benchmarks/gpu_batch.sh STAGE [STAGE...]    # stages run in the order given
#   throughput    env_throughput (BODIES="hopper walker2d" to pick bodies, THROUGHPUT_ARGS for more options)
#   bodies        ChronoGEM walker2d at N = 2^14 and humanoid at N = HUMANOID_N (default 2^12), K = 64 (with goal
#                 sets and heatmaps); the stages walker2d and humanoid run one of them
#   density       the density selection study (3 envs), then density speed on ant rollouts (the stages
#                 density_selection and density_speed run one of them)
#   compare       chronogem compare (ChronoGEM, random walk, RND, SMM) on COMPARE_BODIES (default "hopper
#                 walker2d halfcheetah ant"), N = COMPARE_N (default 2048), K = 4, T = 128, 2 seeds, each body
#                 under COMPARE_S seconds; resumable: unpack an earlier tarball into runs/gpu, carry it, and
#                 set COMPARE_FROM=runs/gpu to continue; COMPARE_PARALLEL=1 runs the bodies at once,
#                 COMPARE_SEEDS seeds (default 2), COMPARE_ARGS more options (e.g. --learner-update-mode eager),
#                 COMPARE_GRAPH_TEST=0 skips the CUDA-graph loop tests run first, COMPARE_DENSITY ChronoGEM's
#                 density options (default: a small NSF, see the stage); the goal sets are not packed
#                 (PACK_EXCLUDE, default "*.npz" in this stage: tar patterns to leave out); KEEP=DIR keeps
#                 all results on the machine in DIR for a resumed call (COMPARE_FROM=DIR) on it while warm
#   scale         benchmarks/explore_scale.py with the bodies' default on SCALE_BODIES (default ant) at N = SCALE_N
#                 (default 2^17), SCALE_S seconds each (default 560); goal sets not packed
#   maze          ChronoGEM on the default maze at N = 2^14, T = 1000 (systematic, capped, 4 epochs per step)
#   c3po          the GPU tests of the graphed updates and loops, then benchmarks/c3po_speed.py: every update mode of
#                 the training iteration at the paper's sizes (hopper, walker2d, ant), beside the loop of the
#                 checkout carried in BASELINE_ROOT (default .old, if there: `git archive REV chronogem c3po
#                 benchmarks/c3po_speed.py benchmarks/common.py | tar -x -C .old`, carried with .whl)
#   c3po_long     C3PO on LONG_GOALS (default hopper's ChronoGEM set) for LONG_S seconds (default 540) into
#                 LONG_DIR/LONG_NAME (default /tmp/c3po_long/hopper, kept on the machine), resuming from the
#                 checkpoint there, replay included; call it again on the warm machine to train on. Only the
#                 metrics, curves, config and policy.pt come back (a paper-size checkpoint is ~0.4 GB)
#   c3po_train    C3PO on hopper: ChronoGEM goals, then random-walk goals, TRAIN_S seconds each (default 250)
#   c3po_eval     cross-validation of the two hopper policies (POLICIES: folder holding c3po_hopper_*/policy.pt,
#                 default runs/gpu, which is git-ignored: pass it to the device as a carried path), renderings,
#                 zero-shot imitation (the stage imitate runs the imitation alone; EXPERT=DIR reuses an expert,
#                 e.g. benchmarks/results/imitate_hopper_cpu/expert, instead of training one)
#
# The wheelhouse needs, beside the script's defaults: zuko (the default NSF backend of the entropy estimate
# and of the bodies' explorers) and pytest, pluggy, iniconfig, packaging, pygments (the GPU tests):
#   ../shared/scripts/gpu_wheelhouse.sh .whl zuko pytest pluggy iniconfig packaging pygments
#
# Every job's results are packed as soon as it ends, so a call that the device tool cuts off still brings
# back the jobs that finished.
set -u
OUT=${OUT:-gpu_out}
mkdir -p "$OUT/r"
# Inductor compiles in-process: its compile-worker pool hung a stage's process at exit on an H100 (2026-12-22,
# the walker2d stage; pytorch/pytorch#162199), and TORCHINDUCTOR_COMPILE_THREADS=1 starts no pool.
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TORCHINDUCTOR_COMPILE_THREADS=${TORCHINDUCTOR_COMPILE_THREADS:-1}
job() {  # job SECONDS NAME COMMAND...: run with a limit, log to $OUT/r/NAME.log, report the exit status
    local limit=$1 name=$2; shift 2
    echo "[$(date +%T)] $name (limit ${limit}s)"
    # SIGINT first: the C3PO trainer checkpoints and writes its policy on it; KILL 20 s later if need be.
    timeout -s INT -k 20 "$limit" "$@" > "$OUT/r/$name.log" 2>&1
    local rc=$?
    echo "[$(date +%T)] $name rc=$rc"
    pack
    return $rc
}
pack() {  # everything so far into $OUT/results.tgz.partNN, so that a call cut off by the device tool's own
    # limit still brings back every job that finished (parts built aside, then moved in; one pack at a
    # time when jobs run in parallel)
    if command -v flock > /dev/null && [ -z "${PACK_LOCKED:-}" ]; then
        ( flock 9; PACK_LOCKED=1 pack ) 9> "$OUT/.pack.lock"; return
    fi
    nvidia-smi --query-gpu=name --format=csv,noheader > "$OUT/r/device.txt" 2>&1
    # PACK_EXCLUDE: tar patterns left out of the parts (read, not globbed here)
    local pats=() excl=() p; read -r -a pats <<< "${PACK_EXCLUDE:-}"
    for p in "${pats[@]}"; do excl+=(--exclude="$p"); done
    rm -rf "$OUT/.pack" && mkdir -p "$OUT/.pack" && tar czf "$OUT/.pack/r.tgz" "${excl[@]}" -C "$OUT/r" . \
        && split -b 4M -d "$OUT/.pack/r.tgz" "$OUT/.pack/results.tgz.part" && rm -f "$OUT/.pack/r.tgz" \
        && rm -f "$OUT"/results.tgz.part* && mv "$OUT"/.pack/results.tgz.part* "$OUT/" && rm -rf "$OUT/.pack"
}
R=$OUT/r
HG=benchmarks/results/explore_scale_hopper_gpu_tempered_goals.npz  # ChronoGEM, N = 2^14, H200
RG=benchmarks/results/random_walk_hopper_goals.npz                 # random walk, N = 2^14, T = 128
E="python benchmarks/explore_scale.py --raw-steps 0 --save-goals --out $R --tag gpu_tempered"
train() {  # train NAME GOALS: c3po train on hopper, stopped by SIGINT after TRAIN_S seconds
    job "${TRAIN_S:-250}" "train_$1" python -m c3po.cli train --env hopper --goals "$2" --out "$R/c3po_hopper_$1" \
        --no-checkpoint-replay --no-tensorboard --log-every 50000 --eval-every 250000 --no-progress
    rm -f "$R/c3po_hopper_$1/checkpoint.pt"  # without the replay it cannot resume exactly; policy.pt is kept
}
[ $# -gt 0 ] || { echo "usage: $0 STAGE... (stages: see the head of this file)" >&2; exit 2; }
for stage in "$@"; do
case "$stage" in
  throughput) job 560 env_throughput python benchmarks/env_throughput.py --no-ablation --out "$R" \
                --bodies ${BODIES:-hopper walker2d halfcheetah ant humanoid} --log2-batches 10 14 17 19 ${THROUGHPUT_ARGS:-} ;;
  bodies|walker2d) job 180 walker2d $E --env walker2d --num-states 16384 ;;&
  bodies|humanoid) job "${HUMANOID_S:-300}" humanoid $E --env humanoid --num-states "${HUMANOID_N:-4096}" ;;&
  bodies|walker2d|humanoid) ;;
  density|density_selection)
    job 380 density_selection python studies/density_selection.py --batch-size 2048 --envs maze hopper ant --out "$R" ;;&
  density|density_speed)
    job 200 density_speed python benchmarks/density_speed.py --out "$R" --variants "nflows eager" "zuko compiled" ;;&
  density|density_selection|density_speed) ;;
  compare)
    # First the GPU tests of the CUDA-graph update inside the training loops (RND's and SMM's among them):
    # if one fails, the stage stops with a line saying so, never switching mode behind the reader's back.
    # COMPARE_GRAPH_TEST=0 skips them (a resumed call on a machine where they passed; or, on purpose, with
    # COMPARE_ARGS="--learner-update-mode eager").
    if [ "${COMPARE_GRAPH_TEST:-1}" != 0 ] && ! job 240 graph_test_loops python -m pytest -q tests/test_sac.py tests/test_sac_loop.py \
        tests/test_baselines.py -k graphed; then
      echo "STOPPED compare: the CUDA-graph loop tests failed ($R/graph_test_loops.log); rerun with" \
           "COMPARE_GRAPH_TEST=0 COMPARE_ARGS='--learner-update-mode eager' to compare with eager updates"
      continue
    fi
    echo "compare options: ${COMPARE_ARGS:-}"
    # The goal sets stay on the machine (OUT/r/compare_BODY/goals/*.npz; KEEP=DIR keeps them after the
    # call): at N = 2^11 one call's sets take about 44 MB, and a call brings back at most 8 files, 64 MB in
    # all. Their timing files and everything measured on them come back. PACK_EXCLUDE="" packs them too;
    # the default holds for the stages after this one in the same call as well.
    PACK_EXCLUDE=${PACK_EXCLUDE-*.npz}
    # COMPARE_PARALLEL=1: the bodies at once, one process each (small N leaves the GPU mostly idle between
    # kernel launches, and the host has 16 cores), all under one COMPARE_S limit.
    bodies=(${COMPARE_BODIES:-hopper walker2d halfcheetah ant})
    # ChronoGEM's density at this N: the CPU comparison's small NSF at lr 1e-3, minibatch 256 (32 updates a
    # step at N = 2^11, K = 4). The defaults are the paper's (8 x 512, lr 3e-5, minibatch 2048), which at
    # N = 2^11 get 4 updates a step where the paper's N = 2^17 gets 256. COMPARE_DENSITY overrides.
    SMALL_N_DENSITY="--density-hparams hidden_features=64,num_layers=4,backend=zuko --lr 1e-3 --batch-size 256"
    # In parallel, each process gets its share of the host's cores for torch's CPU threads (four processes
    # with a thread per core each oversubscribe a 16-core host; the entropy estimate fits on the GPU).
    threads=$(nproc); [ -n "${COMPARE_PARALLEL:-}" ] && threads=$(( threads / ${#bodies[@]} > 0 ? threads / ${#bodies[@]} : 1 ))
    for b in "${bodies[@]}"; do
      [ -n "${COMPARE_FROM:-}" ] && [ -d "$COMPARE_FROM/compare_$b" ] && cp -r "$COMPARE_FROM/compare_$b" "$R/"
      cmd=(env OMP_NUM_THREADS="$threads" python -m chronogem.cli compare --env "$b" --seeds "${COMPARE_SEEDS:-2}" --num-states "${COMPARE_N:-2048}"
           ${COMPARE_DENSITY:-$SMALL_N_DENSITY} --no-progress --out "$R/compare_$b" ${COMPARE_ARGS:-})
      if [ -n "${COMPARE_PARALLEL:-}" ]; then job "${COMPARE_S:-280}" "compare_$b" "${cmd[@]}" & else
        job "${COMPARE_S:-280}" "compare_$b" "${cmd[@]}"; fi
    done
    wait ;;
  scale)
    # The bodies' default (ESS 3/4, systematic) at the paper's scale: SCALE_BODIES (default ant) at N = SCALE_N
    # (default 2^17), each under SCALE_S seconds (default 560); the goal sets stay on the machine (2^17 ant
    # states are about 44 MB compressed)
    PACK_EXCLUDE=${PACK_EXCLUDE-*.npz}
    for b in ${SCALE_BODIES:-ant}; do
      job "${SCALE_S:-560}" "scale_$b" $E --env "$b" --num-states "${SCALE_N:-131072}" --tag "gpu_default_N${SCALE_N:-131072}"
    done ;;
  maze)
    job 560 maze python -m chronogem.cli explore --env maze --num-states 16384 --horizon 1000 --fit-epochs 4 \
        --density-hparams hidden_features=32,num_layers=3,backend=zuko \
        --no-progress --out "$R/explore_maze_gpu"
    rm -f "$R/explore_maze_gpu/goals.npz" ;;  # ancestry of 16384 x 1000 steps: too big to bring back
  c3po)
    # A failing GPU test is reported on its own line; the speed benchmark still runs every mode (each row
    # records its own error), and c3po_long should then be given a mode that passed (LONG_ARGS=--update-mode).
    job "${GRAPH_TEST_S:-300}" graph_tests python -m pytest -q -rs -s tests/test_sac.py tests/test_sac_loop.py tests/test_baselines.py tests/test_c3po.py \
        -k "${GRAPH_TEST_K:-gpu or cuda}" || echo "FAILED graph_tests: see $R/graph_tests.log before trusting a mode"
    base=${BASELINE_ROOT:-.old}; [ -d "$base/c3po" ] && base_arg=(--baseline-root "$base") || base_arg=()
    job "${SPEED_S:-420}" c3po_speed python benchmarks/c3po_speed.py --goals "$HG" "${base_arg[@]}" --out "$R/c3po_speed" \
        ${SPEED_ARGS:-} ;;
  c3po_long)
    name=${LONG_NAME:-hopper}; D=${LONG_DIR:-/tmp/c3po_long}/$name
    resume=(); [ -f "$D/checkpoint.pt" ] && resume=(--resume)
    job "${LONG_S:-540}" "long_$name" python -m c3po.cli train --env "${LONG_ENV:-hopper}" --goals "${LONG_GOALS:-$HG}" \
        --out "$D" "${resume[@]}" --eval-every "${LONG_EVAL:-1000000}" --log-every 250000 --checkpoint-every 0 \
        --no-tensorboard --no-progress ${LONG_ARGS:-}
    mkdir -p "$R/long_$name"
    for f in metrics.csv training.png config.json policy.pt; do [ -f "$D/$f" ] && cp "$D/$f" "$R/long_$name/"; done
    pack ;;
  c3po_train)
    train chronogem "$HG"
    train random_walk "$RG" ;;
  c3po_eval)
    P=${POLICIES:-runs/gpu}
    job 200 evaluate python -m c3po.cli evaluate --env hopper --out "$R/eval_hopper" \
        --policies "chronogem=$P/c3po_hopper_chronogem,random_walk=$P/c3po_hopper_random_walk" \
        --eval-goals "chronogem=$HG,random_walk=$RG" --entropy-of file
    for m in chronogem random_walk; do
      job 120 "render_$m" python -m c3po.cli render --env hopper --policy "$P/c3po_hopper_$m" --goals "$HG" \
          --out "$R/render_hopper_$m"
    done
    ;;&
  c3po_eval|imitate)
    P=${POLICIES:-runs/gpu}
    job "${IMITATE_S:-360}" imitate python -m c3po.cli imitate --env hopper --policy "$P/c3po_hopper_chronogem" \
        --policy "$P/c3po_hopper_random_walk" \
        $([ -n "${EXPERT:-}" ] && echo "--expert $EXPERT" || echo "--train-expert-steps ${EXPERT_STEPS:-300000}") --no-progress \
        --out "$R/imitate_hopper" ;;
  *) echo "unknown stage $stage: see the head of this file for the stages" >&2; exit 2 ;;
esac
done
# The device tool brings back no file above 16 MB and at most 8 files: the tarball travels in 4 MB parts; on
# return, `cat results.tgz.part* | tar xz -C DEST`.
pack
for f in "$R"/*.log; do echo "== $f"; tail -c 400 "$f"; echo; done
# KEEP=DIR: the results stay on the machine there (goal sets included) instead of being deleted, so that a
# next call on the still-warm machine can resume from them (COMPARE_FROM=DIR)
if [ -n "${KEEP:-}" ]; then rm -rf "$KEEP" && mkdir -p "$(dirname "$KEEP")" && mv "$R" "$KEEP"; else rm -rf "$R"; fi
rm -f "$OUT/.pack.lock"
ls -la "$OUT"
