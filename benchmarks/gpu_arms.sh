#!/usr/bin/env bash
# C3PO runs ("arms") that outlive one device call: started detached (setsid) on the GPU machine, they train on
# while the machine stays warm, across calls, with no resume and no recompilation between calls; each call
# brings back what they have written so far.
#
#   bash benchmarks/gpu_arms.sh start SECONDS ARM...   start the arms, then watch them for SECONDS
#   bash benchmarks/gpu_arms.sh sets ENV:METHOD...     start a goal set per ENV:METHOD (detached `chronogem
#                                                      compare --methods METHOD --seeds 1` at SETS_N = 2^14
#                                                      states, K = 4, SETS_T = 128) into ARMS_DIR/sets_ENV_METHOD;
#                                                      its goals: ARMS_DIR/sets_ENV_METHOD/goals/METHOD_seed0.npz
#   bash benchmarks/gpu_arms.sh experts NAME:ENV:OPTIONS...  start a forward-reward expert per word (detached
#                                                      `c3po expert --env ENV OPTIONS`) into ARMS_DIR/NAME
#   bash benchmarks/gpu_arms.sh watch SECONDS          watch the running arms for SECONDS, then pack
#   bash benchmarks/gpu_arms.sh stop                   SIGINT every arm (each writes its checkpoint and
#                                                      policy.pt), wait for them, then pack with the policies
#
# ARM is one word NAME:ENV:GOALS:OPTIONS, OPTIONS being `c3po train` options (quote the word), e.g.
#   "walker_b:walker2d:benchmarks/results/walker2d_goals.npz:--lr 3e-4 --hidden 256,256 --observe-velocity"
# NAME@OTHER starts the arm NAME once the arm OTHER has ended (its ARMS_DIR/OTHER.done, holding its exit
# status): runs one after another have the GPU each to itself, so that the first reaches its length sooner.
# Every arm also gets --no-progress --no-tensorboard --checkpoint-every 0 --no-checkpoint-replay and
# ARMS_ARGS (default: --eval-every 500000 --log-every 250000). The arms run in ARMS_DIR (default
# /tmp/c3po_arms, kept on the machine). An arm whose GOALS file does not exist yet (a set still running) waits
# for it, so that one call can start the sets and the arms that train on them. A pack writes $OUT/arms.tgz.partNN (15 MB parts: the device tool
# brings back at most 8 files of 16 MiB): metrics.csv, config.json, training.png and the log of every arm,
# every policy.pt under 2 MB (the CPU widths; every 4 x 1024 one with `stop`), and every set's goal file,
# summary.json, log.jsonl, its PNGs, table.md and log. Reassemble with `cat arms.tgz.part* | tar xz -C DEST`.
#
# The arms live only while the machine is held: it goes back about 30 s after a call returns, and the arms
# with it. Have the next call (watch, or stop) written before the current one returns and send it at once.
# The arms share the GPU: their speeds are not the loop's speed (benchmarks/c3po_speed.py measures that);
# what they compare is learning per env step. Inductor compiles in-process (TORCHINDUCTOR_COMPILE_THREADS=1):
# its compile-worker pool hung a process at exit on an H100 (2026-12-22, pytorch/pytorch#162199).
set -u
OUT=${OUT:-gpu_out}
D=${ARMS_DIR:-/tmp/c3po_arms}
mkdir -p "$OUT" "$D"
# The patterns match from the start of a command line: a looser one also matches the shell of whoever runs
# this script with those words in its own command (the device tool's), and `stop` would then kill it.
# A path before python (a pyenv shim execs the interpreter by its full path) still matches; only commands
# that write under ARMS_DIR are this script's (another run of c3po on the machine is left alone).
WORKING="^([^ ]*/)?python[0-9.]* -m (c3po\\.cli (train|expert)|chronogem\\.cli (compare|explore)) .*$D/"
WAITING="^bash -c arm_waits=.*$D/"
RUNNING="$WORKING|$WAITING"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TORCHINDUCTOR_COMPILE_THREADS=${TORCHINDUCTOR_COMPILE_THREADS:-1}

pack() {  # pack [policies]: the arms' files so far into $OUT/arms.tgz.partNN
    local files=() d f
    for d in "$D"/*/; do
        [ -d "$d" ] || continue
        for f in metrics.csv config.json training.png history.csv expert.json expert.png "$d"demonstration_seed*.npz; do
            f=${f#$d}; [ -f "$d$f" ] && files+=("${d#$D/}$f"); done
        for f in policy.pt expert.pt; do
            if [ -f "$d$f" ] && { [ "${1:-}" = policies ] || [ "$(stat -c %s "$d$f")" -lt 2000000 ]; }
            then files+=("${d#$D/}$f"); fi
        done
        for f in "$d"goals/*.npz "$d"goals/*.json "$d"goals/*.jsonl "$d"goals/*.png "$d"goals/*.md "$d"summary.json "$d"table.md; do [ -f "$f" ] && files+=("${f#$D/}"); done
    done
    for f in "$D"/*.log; do [ -f "$f" ] && files+=("$(basename "$f")"); done
    nvidia-smi --query-gpu=name --format=csv,noheader > "$D/device.txt" 2>&1 && files+=(device.txt)
    rm -f "$OUT"/arms.tgz.part*
    tar czf - -C "$D" "${files[@]}" | split -b 15M -d - "$OUT/arms.tgz.part"
    ls -la "$OUT"
}

status() {  # the last metrics row of every arm (env steps, eps, running success, eval at 0.25)
    local d
    for d in "$D"/*/; do
        [ -d "$d" ] || continue
        case "$(basename "$d")" in sets_*)
            echo "$(basename "$d"): $(ls "$d"goals 2>/dev/null | tr '\n' ' ')$(tail -c 200 "${d%/}.log" 2>/dev/null | tr '\r\n' '  ' | tail -c 120)"
            continue ;; esac
        if [ -f "${d}history.csv" ]; then  # an expert: its last log record
            echo "$(basename "$d"): $(tail -n 1 "${d}history.csv" | cut -d, -f1,3,4 | tr , ' ') (env steps, return, length)"
            continue; fi
        [ -f "${d}metrics.csv" ] || { echo "$(basename "$d"): no metrics yet"; continue; }
        python3 - "$d" <<'EOF'
import csv, os, sys
rows = list(csv.DictReader(open(os.path.join(sys.argv[1], "metrics.csv"))))
if not rows:
    sys.exit(print(f"{os.path.basename(sys.argv[1].rstrip('/'))}: no metrics yet"))
last = rows[-1]
evals = [r for r in rows if r.get("eval_success@0.25")]
ev = evals[-1]["eval_success@0.25"] if evals else "-"
print(f"{os.path.basename(sys.argv[1].rstrip('/'))}: {int(float(last['env_steps']))} env steps, eps {float(last['eps']):.3f}, "
      f"running success {float(last['success_rate_running']):.2f}, {float(last['env_steps_per_s']):.0f} env steps/s, "
      f"last eval@0.25 {ev}")
EOF
    done
}

watch() {  # watch SECONDS: report every minute, stop watching within 5 s once no arm is left running
    local end=$(( $(date +%s) + $1 )) next=$(( $(date +%s) + 60 ))
    while [ "$(date +%s)" -lt "$end" ]; do
        sleep $(( end - $(date +%s) < 5 ? (end - $(date +%s) > 0 ? end - $(date +%s) : 0) : 5 ))
        pgrep -f "$RUNNING" > /dev/null || { echo "[$(date +%T)]"; status; echo "no arm is running"; return; }
        [ "$(date +%s)" -lt "$next" ] || { echo "[$(date +%T)]"; status; next=$(( next + 60 )); }
    done
    echo "[$(date +%T)]"; status
}

cmd=${1:?usage: $0 start SECONDS ARM... | sets ENV:METHOD... | watch SECONDS | stop}; shift
case "$cmd" in
  start)
    seconds=${1:?start needs SECONDS}; shift
    for arm in "$@"; do
        IFS=: read -r name env goals options <<< "$arm"
        after=""; case "$name" in *@*) after=$D/${name#*@}.done; name=${name%@*} ;; esac
        [ -n "$name" ] && [ -n "$env" ] && [ -n "$goals" ] || { echo "bad arm $arm (NAME[@OTHER]:ENV:GOALS:OPTIONS)"; exit 2; }
        rm -f "$D/$name.done"
        # arm_waits names the waiting shell for watch's pgrep (and stop's pkill, so that no waiting arm starts
        # after a stop); the goal file is written by rename, whole; the shell stays to write NAME.done
        # shellcheck disable=SC2016
        setsid nohup bash -c 'arm_waits=1; until [ -f "$1" ] && { [ -z "$2" ] || [ -f "$2" ]; }; do sleep 5; done
            done_file=$3; shift 3; "$@"; echo $? > "$done_file"' arm "$goals" "$after" "$D/$name.done" \
            python -m c3po.cli train --env "$env" --goals "$goals" --out "$D/$name" --no-progress --no-tensorboard \
            ${ARMS_ARGS:---checkpoint-every 1000000 --no-checkpoint-replay --eval-every 500000 --log-every 250000} \
            $options > "$D/$name.log" 2>&1 < /dev/null &
        echo "started $name: $env on $goals$([ -f "$goals" ] || echo " (waits for it)")${after:+ after ${after##*/}}, $options"
    done
    watch "$seconds"; pack ;;
  sets)
    for spec in "$@"; do
        IFS=: read -r env method <<< "$spec"
        [ -n "$env" ] && [ -n "$method" ] || { echo "bad set $spec (ENV:METHOD)"; exit 2; }
        # SETS_PLATFORM=cpu: JAX (and so the env, on MuJoCo C, and the baseline's learner) on the machine's
        # cores, the entropy measurement still on the GPU: RND's and SMM's 256 envs are latency-bound on MJX
        env ${SETS_PLATFORM:+JAX_PLATFORMS=$SETS_PLATFORM} setsid nohup python -m chronogem.cli compare --env "$env" \
            --methods "$method" --seeds 1 --num-states "${SETS_N:-16384}" --branching 4 --horizon "${SETS_T:-128}" \
            --no-progress --out "$D/sets_${env}_$method" > "$D/sets_${env}_$method.log" 2>&1 < /dev/null &
        echo "started the $method set of $env: $D/sets_${env}_$method/goals/${method}_seed0.npz"
    done ;;
  experts)
    for spec in "$@"; do
        IFS=: read -r name env options <<< "$spec"
        [ -n "$name" ] && [ -n "$env" ] || { echo "bad expert $spec (NAME:ENV:OPTIONS)"; exit 2; }
        setsid nohup python -m c3po.cli expert --env "$env" --out "$D/$name" --no-progress $options \
            > "$D/$name.log" 2>&1 < /dev/null &
        echo "started the expert $name: $env, $options"
    done ;;
  watch) watch "${1:?watch needs SECONDS}"; pack ;;
  stop)
    pkill -f "$WAITING"
    pkill -INT -f "$WORKING"
    for _ in $(seq 90); do pgrep -f "$WORKING" > /dev/null || break; sleep 2; done
    pkill -KILL -f "$WORKING"
    status; pack policies
    for f in "$D"/*.log; do echo "== $f"; tail -n 3 "$f"; done ;;
  *) echo "unknown command $cmd" >&2; exit 2 ;;
esac
