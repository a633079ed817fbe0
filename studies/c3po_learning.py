"""C3PO runs side by side: evaluation success at the fixed thresholds and the curriculum's eps against env
steps, from each run's metrics.csv, and the success of each run at the env steps they share.

    python studies/c3po_learning.py --runs new=benchmarks/results/c3po_long_hopper_gpu \\
        reference=benchmarks/results/c3po_train_hopper_gpu/chronogem --out benchmarks/results/c3po_learning_hopper

Writes OUT.csv (every evaluation row of every run), OUT.md (success at each of ``--eps``, hopper's 1, 0.25,
0.1 by default, of each run at the evaluation steps common to all runs, and each run's last evaluation) and
OUT.png (c3po.report's training curves at those eps; the running success too for two runs or fewer). The
maze's evaluations: ``--eps 400 100 25``.
"""

from __future__ import annotations

import argparse
import csv
import math


from c3po.report import plot_training_curves, read_training_metrics  # noqa: E402
from chronogem.files import atomic_file, write_text  # noqa: E402
from chronogem.report import markdown_table  # noqa: E402

EPS = ("1", "0.25", "0.1")


def evaluations(run: str, eps: tuple[str, ...] = EPS) -> list[dict[str, float]]:
    """The rows of a run's metrics that hold an evaluation: env_steps, eps, eval_success@E for E in ``eps``
    (as the metrics name them: "25", "0.25")."""
    m = read_training_metrics(run)
    rows = []
    for i, steps in enumerate(m["env_steps"]):
        ev = {e: m.get(f"eval_success@{e}", [math.nan] * len(m["env_steps"]))[i] for e in eps}
        if not all(math.isnan(v) for v in ev.values()):
            rows.append({"env_steps": int(steps), "eps": float(m["eps"][i]), **ev})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", required=True, metavar="NAME=DIR", help="C3PO run folders, each named")
    p.add_argument("--out", required=True, help="output path without extension")
    p.add_argument("--title", default="C3PO training", help="figure title")
    p.add_argument("--eps", nargs="+", default=list(EPS), help="evaluation eps, as metrics.csv names them")
    args = p.parse_args()
    runs = dict(r.split("=", 1) for r in args.runs)
    eps = tuple(args.eps)
    evals = {name: evaluations(path, eps) for name, path in runs.items()}

    def write_csv(f) -> None:
        w = csv.writer(f)
        w.writerow(["run", "env_steps", "eps", *(f"eval_success@{e}" for e in eps)])
        for name, rows in evals.items():
            for r in rows:
                w.writerow([name, r["env_steps"], r["eps"], *(r[e] for e in eps)])

    atomic_file(args.out + ".csv", write_csv)
    common = sorted(set.intersection(*(set(r["env_steps"] for r in rows) for rows in evals.values())))
    table = [[s] + [next(r for r in evals[n] if r["env_steps"] == s)[e] for n in runs for e in eps] for s in common]
    last = [[n, rows[-1]["env_steps"], rows[-1]["eps"], *(rows[-1][e] for e in eps)]
            for n, rows in evals.items() if rows]
    md = [f"# {args.title}\n", "Evaluation success on the held-out goals at fixed eps (deterministic policy).\n",
          "## At the evaluation steps every run has\n",
          markdown_table(["env steps"] + [f"{n} @{e}" for n in runs for e in eps], table) if table else "none\n",
          "## Last evaluation of each run\n",
          markdown_table(["run", "env steps", "curriculum eps", *(f"success @{e}" for e in eps)], last)]
    write_text(args.out + ".md", "\n".join(md))
    plot_training_curves(args.out + ".png", runs, args.title, eval_eps=list(eps), running=len(runs) <= 2)
    print("\n".join(md))


if __name__ == "__main__":
    main()
