#!/usr/bin/env bash
# The device tool sends the working tree (64 MiB with the wheelhouse), and benchmarks/results/ alone outgrew
# that: before a GPU hold, move the results a call does not read out of the tree, and put them back after.
#
#   bash benchmarks/gpu_carry.sh aside KEEP...   move every file under benchmarks/results/ but the KEEP paths
#                                                (the goal files the call reads) to ASIDE (default
#                                                /tmp/gpu_carry_aside); print the tree's size then
#   bash benchmarks/gpu_carry.sh back            move them back (git status is then as before)
#
# Commit nothing while files are aside: git would see them deleted.
set -euo pipefail
cd "$(dirname "$0")/.."
A=${ASIDE:-/tmp/gpu_carry_aside}
size() {
    python3 - <<'PY'
import os, subprocess
out = subprocess.run("git ls-files -z; git ls-files -z --others --exclude-standard", shell=True,
                     capture_output=True, check=True).stdout.split(b"\0")
files = [f for f in out if f and os.path.isfile(f)]
whl = sum(os.path.getsize(os.path.join(".whl", f)) for f in os.listdir(".whl")) if os.path.isdir(".whl") else 0
print(f"the tree: {sum(map(os.path.getsize, files)) / 2**20:.1f} MiB, the wheelhouse {whl / 2**20:.1f} MiB")
PY
}
case "${1:-}" in
  aside)
    shift
    [ ! -e "$A" ] || { echo "$A exists: run 'back' first (or set ASIDE)" >&2; exit 2; }
    for k in "$@"; do [ -f "$k" ] || { echo "no file $k to keep" >&2; exit 2; }; done
    mkdir -p "$A"
    git ls-files benchmarks/results | while read -r f; do
        for k in "$@"; do [ "$f" = "$k" ] && continue 2; done
        mkdir -p "$A/$(dirname "$f")"; mv "$f" "$A/$f"
    done
    size ;;
  back)
    [ -d "$A" ] || { echo "nothing aside in $A" >&2; exit 2; }
    (cd "$A" && find . -type f -print0) | while IFS= read -r -d '' f; do
        mkdir -p "$(dirname "$f")"; mv "$A/$f" "$f"
    done
    rm -rf "$A"; size ;;
  *) echo "usage: $0 aside KEEP... | back" >&2; exit 2 ;;
esac
