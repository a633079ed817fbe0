"""How far a goal set lies from where C3PO's episodes start: C3PO's distance (the max over bodies of the
squared distance) from the env's reset pose (seed 0) to every goal, as quantiles, and the share of goals a
body that never moves would reach at each eps (the stand-still baseline of a success curve), with that
curve's AUC on `c3po evaluate`'s default grid (the baseline of an AUC).

    python studies/goal_spread_from_start.py --out benchmarks/results/goal_spread_from_start_cpu_2026-12-24 \\
        ant=benchmarks/results/explore_scale_ant_gpu_tempered_goals.npz hopper=...

Writes ``goal_spread.json`` and ``goal_spread.md`` in --out.
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np
import torch

import chronogem  # noqa: F401  (JAX's memory setting first)
from c3po.evaluate import auc, eps_grid, success_curve
from c3po.goals import body_points, goal_distance, goal_layout
from chronogem import bridge, envs
from chronogem.dataset import load_goals
from chronogem.files import file_record, write_json, write_text
from chronogem.report import markdown_table

QUANTILES = (0.1, 0.5, 0.9)
EPS = (2000.0, 1000.0, 100.0, 10.0, 1.0, 0.25, 0.1)


def spread(env_name: str, file: str) -> dict:
    """The quantiles of the reset pose's distance to every goal of ``file``, and the stand-still success share
    at each of ``EPS``."""
    env = envs.make(env_name)
    start = bridge.to_torch(env.reset(jax.random.key(0), 1).obs).float()
    goals = load_goals(file, env=env_name).obs.float()
    layout = goal_layout(env)
    d = goal_distance(body_points(layout, start.expand(len(goals), -1)), body_points(layout, goals)).numpy()
    return {"goals": file_record(file), "num_goals": len(goals),
            "quantiles": {str(q): float(np.quantile(d, q)) for q in QUANTILES},
            "stand_still_success": {str(e): float((d < e).mean()) for e in EPS},
            "stand_still_auc": stand_still_auc(env_name, d)}


def stand_still_auc(env_name: str, distance: np.ndarray) -> float:
    """The AUC of a body that stays at its reset pose, on ``c3po evaluate``'s default grid for the env (its
    closest distance to each goal is its distance from the reset pose)."""
    eps = eps_grid(env_name)
    return auc(eps, success_curve(distance, eps))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sets", nargs="+", metavar="ENV=FILE", help="a body and one of its goal files")
    p.add_argument("--out", required=True, help="output folder")
    args = p.parse_args()
    torch.set_grad_enabled(False)
    rows = {}
    for item in args.sets:
        env_name, file = item.split("=", 1)
        rows[env_name] = spread(env_name, file)
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "goal_spread.json"), {"device": "CPU", "sets": rows})
    header = ["body", "distance from the reset pose, 10 / 50 / 90 %",
              "stand-still success at eps " + " / ".join(f"{e:g}" for e in EPS), "stand-still AUC"]
    cells = [[name, " / ".join(f"{v:.3g}" for v in r["quantiles"].values()),
              " / ".join(f"{v:.3f}" for v in r["stand_still_success"].values()), f"{r['stand_still_auc']:.3f}"]
             for name, r in rows.items()]
    write_text(os.path.join(args.out, "goal_spread.md"), markdown_table(header, cells))
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
