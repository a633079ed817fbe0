"""The weight-rule study across bodies: reads each body's ``weight_rule.json`` (``studies/weight_rule.py``)
and sets the variants side by side, per body and estimator, each seed a point and their mean a line:

    python studies/weight_rule_bodies.py hopper walker2d halfcheetah ant \
        --root benchmarks/results/weight_rule_cpu --variants ess_half coords_capped

Writes ROOT/bodies.md (per body and variant: the mean of each estimate over the seeds, with the seeds'
values, and the variant's seeds' wins against the first variant, seed by seed) and ROOT/bodies.png.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

ESTIMATES = {"entropy": "entropy bound", "entropy_knn": "k-NN, k = 3", "entropy_knn20": "k-NN, k = 20",
             "entropy_knn_thinned": "k-NN, k = 3, one per parent", "grid_occupied": "grid cells occupied"}


def values(rows: list[dict[str, Any]], variant: str, key: str) -> dict[int, float | None]:
    """Seed -> the estimate ``key`` of ``variant`` (None where the set collapsed; a seed measured without
    that estimate is left out)."""
    return {r["seed"]: r.get(key) for r in rows if r["variant"] == variant and (key in r or "collapsed" in r)}


def wins(rows: list[dict[str, Any]], variant: str, against: str, key: str) -> tuple[int, int]:
    """Seeds where ``variant``'s estimate is above ``against``'s, and seeds where both have one."""
    a, b = values(rows, variant, key), values(rows, against, key)
    both = [s for s in a if s in b and a[s] is not None and b[s] is not None]
    return sum(a[s] > b[s] for s in both), len(both)


def cell(vals: dict[int, float | None]) -> str:
    """"mean (seed values)" of one variant's estimate; "collapsed" marks a seed without one."""
    if not vals:
        return "-"
    got = [v for v in vals.values() if v is not None]
    each = " / ".join("collapsed" if v is None else f"{v:.3g}" for _, v in sorted(vals.items()))
    return f"{np.mean(got):.3g} ({each})" if got else f"- ({each})"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bodies", nargs="+")
    p.add_argument("--root", required=True, help="folder holding BODY/weight_rule.json")
    p.add_argument("--variants", nargs="+", required=True, help="the first is the one the others are set against")
    args = p.parse_args()
    from chronogem.files import write_text as write_atomic
    from chronogem.report import markdown_table
    from chronogem import plots

    studies = {}
    for body in args.bodies:
        with open(os.path.join(args.root, body, "weight_rule.json")) as f:
            studies[body] = json.load(f)
    first = args.variants[0]
    header = ["body", "variant", "seeds", *ESTIMATES.values(), *[f"{v}: seeds above {first}" for v in
                                                                  list(ESTIMATES.values())[:4]]]
    table = []
    for body, study in studies.items():
        for variant in args.variants:
            seeds = sorted(r["seed"] for r in study["rows"] if r["variant"] == variant)
            if not seeds:
                continue
            above = [("" if variant == first else "%d of %d" % wins(study["rows"], variant, first, key))
                     for key in list(ESTIMATES)[:4]]
            table.append([body, variant, len(seeds), *[cell(values(study["rows"], variant, k)) for k in ESTIMATES],
                          *above])
    device = next(iter(studies.values()))["device"]
    md = (f"# ChronoGEM's weight rule across bodies: {device}, {time.strftime('%Y-%m-%d')}\n\n"
          f"From `studies/weight_rule.py` (each body's weight_rule.md has the step records); entropies in nats "
          f"on the joint coordinates, each cell the mean over the seeds and, in brackets, each seed's value.\n\n"
          + markdown_table(header, table) + "\n")
    write_atomic(os.path.join(args.root, "bodies.md"), md)
    plt = plots.pyplot()
    keys = list(ESTIMATES)[:4]
    fig, axes = plt.subplots(len(keys), len(studies), figsize=(3.2 * len(studies), 2.4 * len(keys)), squeeze=False)
    for j, (body, study) in enumerate(studies.items()):
        for i, key in enumerate(keys):
            ax = axes[i][j]
            for x, variant in enumerate(args.variants):
                got = [v for v in values(study["rows"], variant, key).values() if v is not None]
                if got:
                    ax.hlines(np.mean(got), x - 0.3, x + 0.3, color="C%d" % x)
                    ax.plot([x] * len(got), got, "o", color="C%d" % x, ms=4)
            ax.set_xticks(range(len(args.variants)), args.variants, rotation=20, fontsize=7)
            ax.set_title(f"{body}: {ESTIMATES[key]}", fontsize=8)
    fig.suptitle(f"ChronoGEM's weight rule (nats, joint coordinates; points: seeds, lines: their mean), {device}",
                 fontsize=9)
    fig.tight_layout()
    plots.save_png(os.path.join(args.root, "bodies.png"), fig)
    print(md)


if __name__ == "__main__":
    main()
