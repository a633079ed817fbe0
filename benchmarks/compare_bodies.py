"""One table and one figure over several `chronogem compare` runs (one per env): each method's entropy upper
bound per env (mean ± standard deviation over seeds) and whether the paper's ordering holds there
(ChronoGEM highest, the random walk lowest; by the means and, stricter, by every seed).

    python benchmarks/compare_bodies.py runs/gpu/compare_hopper runs/gpu/compare_ant ... \
        --out benchmarks/results/compare_bodies_gpu

Writes OUT.md, OUT.json and OUT.png (one panel per env: every seed as a dot, the mean as a line). Reads
each folder's metrics/METHOD_seedS.json and summary.json, so it also works on a comparison cut short
(whatever seeds finished; the table says how many each method has).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from chronogem import plots  # noqa: E402
from chronogem.compare import METHODS, ordering_text, paper_ordering  # noqa: E402
from chronogem.files import write_json, write_text  # noqa: E402


def load_run(folder: str) -> dict:
    """A comparison folder's env, device, measured size and per-seed entropies ``{method: [nats]}``."""
    summary_path = os.path.join(folder, "summary.json")
    if not os.path.exists(summary_path):
        raise FileNotFoundError(f"{folder} holds no summary.json: not a finished `chronogem compare` output")
    with open(summary_path) as f:
        summary = json.load(f)
    entropies: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(glob.glob(os.path.join(folder, "metrics", "*_seed*.json"))):
        if path.endswith(".timing.json"):
            continue
        with open(path) as f:
            rec = json.load(f)
        entropies.setdefault(rec["method"], []).append((rec["seed"], rec["entropy"]))
    order = [m for m in METHODS if m in entropies] + sorted(set(entropies) - set(METHODS))
    return {"env": summary["env"], "device": summary["device"], "measured_states": summary["measured_states"],
            "interactions": summary["interactions_per_method"], "entropy_dims": summary.get("entropy_dims"),
            "entropies": {m: [e for _, e in sorted(entropies[m])] for m in order}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", help="`chronogem compare` output folders, one per env")
    parser.add_argument("--out", required=True, help="prefix of the files written (OUT.md, OUT.json, OUT.png)")
    args = parser.parse_args(argv)
    runs = [load_run(f) for f in args.folders]
    methods = [m for m in METHODS if any(m in r["entropies"] for r in runs)]
    lines = ["| env | device | states measured | " + " | ".join(methods) + " | the paper's ordering |",
             "|" + "---|" * (len(methods) + 4)]
    for run in runs:
        run["paper_ordering"] = paper_ordering(run["entropies"])
        cells = []
        for m in methods:
            v = run["entropies"].get(m, [])
            cells.append(f"{np.mean(v):.3g} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.2g} ({len(v)})" if v else "n/a")
        lines.append(f"| {run['env']} | {run['device']} | {run['measured_states']} | " + " | ".join(cells)
                     + f" | {ordering_text(run['paper_ordering'])} |")
    text = ("# Exploration comparison across envs\n\nEntropy upper bound (nats; held-out cross-entropy, the same "
            "model for every method) per method: mean ± standard deviation over seeds (number of seeds).\n\n"
            + "\n".join(lines) + "\n\n" + "\n".join(f"- {r['env']}: ordering {' > '.join(r['paper_ordering']['ordering'])}"
                                                    f" ({r['interactions']} environment steps per method)" for r in runs)
            + "\n")
    write_text(args.out + ".md", text)
    write_json(args.out + ".json", runs, default=float)
    plots.entropy_panels(args.out + ".png", {r["env"]: r["entropies"] for r in runs})
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
