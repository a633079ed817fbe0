"""Why the two entropy estimators of `chronogem compare` can disagree: spread against clumping, read from the
measured coordinates that every comparison stores (metrics/METHOD_seedS.coords.npy, no goal set needed).

    python studies/compare_neighbours.py runs/cpu512i/compare_hopper ... \
        --out benchmarks/results/compare_bodies_cpu_N512_intrinsic/neighbours

Per env, method and seed, over the coordinates that vary:
- the Gaussian entropy of the set's covariance, 0.5 log det(2 pi e C): the largest entropy any distribution
  with that covariance can have, so a measure of spread that ignores how the states are arranged inside it;
- the median distance from a state to its nearest other state;
- the Kozachenko-Leonenko k-NN entropy at k = 3 (the comparison's) and at a larger k: it reads the local
  density at the states, so a set made of tight families (ChronoGEM's resampling keeps the children of a
  few parents, one step apart) reads low even where it spreads wide.
Writes OUT.md, OUT.json and OUT.png (per env, k-NN entropy against the Gaussian entropy, one dot per seed).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re

import numpy as np


import torch  # noqa: E402

from chronogem.dataset import distinct_rows  # noqa: E402
from chronogem.files import write_json, write_text  # noqa: E402
from chronogem.metrics import constant_axes, knn_entropy, nearest_neighbours  # noqa: E402
from chronogem.plots import pyplot  # noqa: E402
from chronogem.report import markdown_table, pm  # noqa: E402


def gaussian_entropy(x: np.ndarray) -> float:
    """0.5 log det(2 pi e C) of the rows of ``x`` (n, d), in nats."""
    cov = np.atleast_2d(np.cov(x, rowvar=False))
    sign, logdet = np.linalg.slogdet(cov)
    return float(0.5 * (x.shape[1] * np.log(2 * np.pi * np.e) + logdet)) if sign > 0 else float("-inf")


def _pm(values: list[float]) -> str:
    """Mean ± sample standard deviation over seeds (0 for one seed), as the comparison's tables give it."""
    return pm(float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0)


def measure(coords: np.ndarray, big_k: int) -> dict[str, float]:
    """The measures above for one set of coordinates (n, d)."""
    t = torch.from_numpy(coords.astype(np.float64))
    t = t[:, ~constant_axes(t)]  # the columns and rows the estimators see
    t = t[distinct_rows(t)]
    nn, _ = nearest_neighbours(t, torch.arange(len(t)), 1)
    return {"dims": t.shape[1], "gaussian": gaussian_entropy(t.numpy()), "nn_median": float(nn[:, 0].median()),
            "knn3": float(knn_entropy(t, k=3).entropy), f"knn{big_k}": float(knn_entropy(t, k=big_k).entropy)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folders", nargs="+", help="`chronogem compare` output folders")
    p.add_argument("--out", required=True, help="output path without extension")
    p.add_argument("--big-k", type=int, default=20, help="the larger k of the k-NN entropy (default: 20)")
    args = p.parse_args()
    plt = pyplot()
    rows, result = [], {}
    fig, axes = plt.subplots(1, len(args.folders), figsize=(4 * len(args.folders), 3.6), squeeze=False)
    for ax, folder in zip(axes[0], args.folders):
        with open(os.path.join(folder, "summary.json")) as f:
            env = json.load(f)["env"]
        per_method: dict[str, list[dict]] = {}
        for path in sorted(glob.glob(os.path.join(folder, "metrics", "*_seed*.coords.npy"))):
            method, seed = re.match(r"(.+)_seed(\d+)\.coords\.npy", os.path.basename(path)).groups()
            per_method.setdefault(method, []).append({"seed": int(seed), **measure(np.load(path), args.big_k)})
        result[env] = per_method
        for method, runs in per_method.items():
            col = {key: [r[key] for r in runs] for key in runs[0] if key != "seed"}
            values = (col["gaussian"], col["nn_median"], col["knn3"], col[f"knn{args.big_k}"])
            rows.append([env, method, len(runs), runs[0]["dims"]] + [_pm(v) for v in values])
            ax.scatter(col["gaussian"], col["knn3"], label=method)
        ax.set_title(env)
        ax.set_xlabel("Gaussian entropy of the covariance (nats)")
        ax.set_ylabel("k-NN entropy, k = 3 (nats)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out + ".png", dpi=120)
    write_json(args.out + ".json", {"folders": args.folders, "big_k": args.big_k, "envs": result})
    table = markdown_table(["env", "method", "seeds", "coordinates", "Gaussian entropy (nats)",
                            "median nearest-neighbour distance", "k-NN entropy, k = 3", f"k-NN entropy, k = {args.big_k}"],
                           rows)
    write_text(args.out + ".md", "# Spread and clumping of the compared sets\n\nRead from each run's measured "
               "coordinates (`studies/compare_neighbours.py`); mean ± standard deviation over seeds.\n\n" + table)
    print(table)


if __name__ == "__main__":
    main()
