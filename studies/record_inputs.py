"""Record the inputs of a committed run folder that was written before runs recorded their own: each input
file's path (as the run was given it) and its sha256, into FOLDER/inputs.json (``chronogem.files.file_record``).

    python studies/record_inputs.py benchmarks/results/c3po_cpu/hopper_chronogem \\
        goals=benchmarks/results/explore_scale_hopper_gpu_tempered_goals.npz --source "studies/c3po_cpu_campaign.sh"

The folder's own files are left as they are; ``--source`` says how the inputs are known (the command or
script that made the run).
"""

from __future__ import annotations

import argparse
import os
import time

from chronogem.files import file_record, write_json


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="the run folder")
    p.add_argument("inputs", nargs="+", metavar="NAME=PATH", help="each input the run read, by name")
    p.add_argument("--source", required=True, help="how the inputs are known (the command or script)")
    args = p.parse_args()
    if not os.path.isdir(args.folder):
        raise SystemExit(f"error: {args.folder} is not a folder")
    named = dict(item.split("=", 1) for item in args.inputs)
    records = {name: file_record(path) for name, path in named.items()}
    missing = [name for name, r in records.items() if r["sha256"] is None]
    if missing:
        raise SystemExit(f"error: no file for input(s) {missing}")
    write_json(os.path.join(args.folder, "inputs.json"),
               {"inputs": records, "known_from": args.source, "recorded": time.strftime("%Y-%m-%d")})
    print(f"{args.folder}/inputs.json: " + ", ".join(f"{n} {r['sha256'][:12]}" for n, r in records.items()))


if __name__ == "__main__":
    main()
