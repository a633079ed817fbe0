"""One table and one figure per estimator over several `chronogem compare` runs (one per env): each method's
entropy upper bound and, where the runs measured it, k-NN entropy per env (mean ± standard deviation over
seeds) and whether the paper's ordering holds there (ChronoGEM highest, the random walk lowest; by the means
and, stricter, by every seed).

    python studies/compare_bodies.py runs/gpu/compare_hopper runs/gpu/compare_ant ... \
        --out benchmarks/results/compare_bodies_gpu

Writes OUT.md, OUT.json, OUT.png (the bound; one panel per env: every seed as a dot, the mean as a line) and
OUT_knn.png (the k-NN entropy). Reads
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


from chronogem import plots  # noqa: E402
from chronogem.compare import METHODS  # noqa: E402
from chronogem.compare_report import ordering_text, paper_ordering  # noqa: E402
from chronogem.files import write_json, write_text  # noqa: E402
from chronogem.report import markdown_table  # noqa: E402

ESTIMATORS = {"entropy": "entropies", "entropy_knn": "entropies_knn"}  # metrics field -> the run record's key


def load_run(folder: str) -> dict:
    """A comparison folder's env, device, measured size and per-seed entropies ``{method: [nats]}``."""
    summary_path = os.path.join(folder, "summary.json")
    if not os.path.exists(summary_path):
        raise FileNotFoundError(f"{folder} holds no summary.json: not a finished `chronogem compare` output")
    with open(summary_path) as f:
        summary = json.load(f)
    entropies: dict[str, dict[str, list[tuple[int, float]]]] = {key: {} for key in ESTIMATORS}
    for path in sorted(glob.glob(os.path.join(folder, "metrics", "*_seed*.json"))):
        if path.endswith(".timing.json"):
            continue
        with open(path) as f:
            rec = json.load(f)
        for key in ESTIMATORS:
            if rec.get(key) is not None:
                entropies[key].setdefault(rec["method"], []).append((rec["seed"], rec[key]))
    found = entropies["entropy"]
    order = [m for m in METHODS if m in found] + sorted(set(found) - set(METHODS))
    run = {"env": summary["env"], "device": summary["device"], "measured_states": summary["measured_states"],
           "interactions": summary["interactions_per_method"], "entropy_dims": summary.get("entropy_dims"),
           "coordinates": summary.get("coordinates") or ["observations"]}
    for key, field in ESTIMATORS.items():
        run[field] = {m: [e for _, e in sorted(entropies[key][m])] for m in order if m in entropies[key]}
    return run


def estimator_table(runs: list[dict], field: str, methods: list[str]) -> list[str]:
    """Markdown lines of one estimator's table (``field`` of each run), with the paper's ordering by it."""
    rows = []
    for run in runs:
        if not run[field]:
            continue
        run[field + "_paper_ordering"] = verdict = paper_ordering(run[field])
        cells = []
        for m in methods:
            v = run[field].get(m, [])
            cells.append(f"{np.mean(v):.3g} ± {np.std(v, ddof=1) if len(v) > 1 else 0:.2g} ({len(v)})" if v else "n/a")
        rows.append([run["env"], run["device"], ", ".join(run["coordinates"]), run["measured_states"], *cells,
                     ordering_text(verdict)])
    header = ["env", "device", "coordinates", "states measured", *methods, "the paper's ordering"]
    return markdown_table(header, rows).splitlines()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", help="`chronogem compare` output folders, one per env")
    parser.add_argument("--out", required=True, help="prefix of the files written (OUT.md, OUT.json, OUT.png)")
    args = parser.parse_args(argv)
    runs = [load_run(f) for f in args.folders]
    methods = [m for m in METHODS if any(m in r["entropies"] for r in runs)]
    text = "# Exploration comparison across envs\n"
    for field, title in (("entropies", "Entropy upper bound (nats; held-out cross-entropy, the same model for every "
                                       "method)"),
                         ("entropies_knn", "k-NN entropy (nats; Kozachenko-Leonenko)")):
        if any(r[field] for r in runs):
            text += (f"\n{title} per method: mean ± standard deviation over seeds (number of seeds).\n\n"
                     + "\n".join(estimator_table(runs, field, methods)) + "\n\n"
                     + "\n".join(f"- {r['env']}: ordering {' > '.join(r[field + '_paper_ordering']['ordering'])}"
                                  f" ({r['interactions']} environment steps per method)" for r in runs if r[field])
                     + "\n")
    write_text(args.out + ".md", text)
    write_json(args.out + ".json", runs, default=float)
    plots.entropy_panels(args.out + ".png", {r["env"]: r["entropies"] for r in runs})
    if any(r["entropies_knn"] for r in runs):
        plots.entropy_panels(args.out + "_knn.png", {r["env"]: r["entropies_knn"] for r in runs if r["entropies_knn"]},
                             ylabel="k-NN entropy (nats)")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
