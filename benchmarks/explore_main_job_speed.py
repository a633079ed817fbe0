"""The main job (`chronogem explore`: ChronoGEM on the maze, N = 2048, K = 4, T = 1000) timed with its
settings before and after a candidate CPU speed-up, one after the other in one call, on the same machine,
for each seed asked (variants take turns within a seed, so that the machine's drift falls on all alike):

    python benchmarks/explore_main_job_speed.py --seeds 0 1 2 --variants before two_epochs two_epochs_two_layers \
        --out benchmarks/results/explore_main_job_speed_cpu_seeds

- before: nflows' NSF (32 x 3) run eagerly, 4 epochs of the fit a step at lr 1e-3 (the reference of the
  studies in docs/maze.md; nflows_compiled below is ``env_defaults("maze")``);
- zuko_compiled: zuko's NSF of the same size with the fit step and the scoring compiled by
  ``torch.compile`` on the CPU too (``ExplorerConfig.compile_density``);
- two_epochs: nflows' NSF as before, 2 epochs a step at lr 2e-3 (the fit's cost is its passes over the
  candidates and the flow's layers: from 2048 rows up, the minibatch size and the layers' width barely
  change it);
- two_epochs_two_layers: the same with 2 layers of the flow instead of 3;
- batch_512: nflows' NSF as before, one epoch a step of 512-row minibatches: the default's 16 Adam steps a
  step, each on a quarter of the rows (below 2048 rows an eager step of this small flow costs mostly its
  kernel launches, so a quarter of the rows costs much more than a quarter of the time);
- zuko_compiled_batch_512: the same schedule with zuko's NSF compiled;
- nflows_compiled: the default's flow and schedule (nflows' NSF, 32 x 3, 4 epochs at lr 1e-3), its fit
  step and scoring compiled (the layers' static-shape spline, ``density.flows.rq_spline_forward``, makes
  them traceable);
- nflows_eager: the same, eager;
- grid_N2048: a smoothed histogram of 128 x 128 cells, a kernel of one cell (``density.grid``), fitted in
  closed form each step, N = 2048;
- grid: the same at N = 4096 (the maze's defaults);
- grid_slide: the same under the "slide" collision rule (a blocked move keeps its part along the wall's
  face; the sets C3PO's maze recipe trains on).
``--merge DIR...`` writes one report over earlier calls (more seeds in a later call).
``--before-root DIR`` runs ``before`` from another checkout (e.g. one made by ``git archive REV chronogem |
tar -x -C DIR``), so that "before" is the code before a change to the flow itself; the others always run
from this one.
The maze's defaults take a candidate only once this measures it faster with room shares not measurably worse over the seeds.

Each run's wall time, its fit, scoring and simulation seconds, and its final room shares (the share of the
N states in each room) are written to OUT/explore_main_job_speed.json and .md; the runs' own folders
(goals, heatmap, summary) go to OUT/runs. A run's compilation counts in its
wall time (the first call on a machine; torch's and JAX's caches make later calls faster).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Every variant names its density and N: the maze's defaults (a grid density, N = 4096) differ from the NSF's.
NSF = ["--density", "nsf", "--num-states", "2048"]
NFLOWS = [*NSF, "--density-hparams", "hidden_features=32,num_layers=3,backend=nflows", "--no-compile-density"]
GRID = ["--density", "grid", "--density-hparams", "cells=128,bandwidth=1.0", "--no-compile-density"]
VARIANTS = {  # every option spelled out, so that a change of the maze's defaults does not move a variant
    "before": [*NFLOWS, "--fit-epochs", "4", "--lr", "1e-3"],
    "zuko_compiled": [*NSF, "--density-hparams", "hidden_features=32,num_layers=3,backend=zuko", "--compile-density",
                      "--fit-epochs", "4", "--lr", "1e-3"],
    "two_epochs": [*NFLOWS, "--fit-epochs", "2", "--lr", "2e-3"],
    "two_epochs_two_layers": [*NSF, "--density-hparams", "hidden_features=32,num_layers=2,backend=nflows",
                              "--no-compile-density", "--fit-epochs", "2", "--lr", "2e-3"],
    "batch_512": [*NFLOWS, "--fit-epochs", "1", "--batch-size", "512", "--lr", "1e-3"],
    "zuko_compiled_batch_512": [*NSF, "--density-hparams", "hidden_features=32,num_layers=3,backend=zuko",
                                "--compile-density", "--fit-epochs", "1", "--batch-size", "512", "--lr", "1e-3"],
    "nflows_compiled": [*NSF, "--density-hparams", "hidden_features=32,num_layers=3,backend=nflows",
                        "--compile-density", "--fit-epochs", "4", "--lr", "1e-3"],
    "nflows_eager": [*NFLOWS, "--fit-epochs", "4", "--lr", "1e-3"],
    "grid_N2048": [*GRID, "--num-states", "2048"],
    "grid": [*GRID, "--num-states", "4096"],
    "grid_slide": [*GRID, "--num-states", "4096", "--env-overrides", "collision=slide"],
}


def run(name: str, seed: int, out: str, root: str = ROOT) -> dict:
    """One run of variant ``name`` from the checkout ``root`` (``python -m`` imports the chronogem found
    there), its folder OUT/runs/NAME_seedS made afresh; its summary and wall time."""
    folder = os.path.join(out, "runs", f"{name}_seed{seed}")  # as given: the report names it so
    shutil.rmtree(folder, ignore_errors=True)
    cmd = [sys.executable, "-m", "chronogem.cli", "explore", "--no-progress", "--no-ancestry", "--log-every", "0",
           "--seed", str(seed), "--out", os.path.abspath(folder), *VARIANTS[name]]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    cmd[cmd.index("--out") + 1] = folder
    if proc.returncode:
        return {"variant": name, "seed": seed, "command": " ".join(cmd[2:]),
                "error": proc.stderr.strip().splitlines()[-1:]}
    summary = json.load(open(os.path.join(folder, "summary.json")))
    return {"variant": name, "seed": seed, "command": " ".join(cmd[2:]), "process_wall_s": wall, **summary}


def _checkout_name(root: str) -> str:
    """How the report names the checkout that ran ``before``: this one, or the other's folder name."""
    return "this checkout" if os.path.abspath(root) == ROOT else os.path.basename(os.path.abspath(root))


@functools.cache
def uniform_room_shares() -> dict[str, float]:
    """The default maze's room shares under a uniform spread over its free space (``Maze.uniform_room_shares``)."""
    from chronogem import envs

    return envs.make("maze").uniform_room_shares()


def distance_to_uniform(shares: dict[str, float], uniform: dict[str, float]) -> float:
    """Total-variation distance between a run's room shares and the uniform ones (0: uniform)."""
    return 0.5 * sum(abs(shares.get(r, 0.0) - u) for r, u in uniform.items())


def report(rows: list[dict], load: list, out: str, before_label: str = "this checkout", calls: int = 1,
           before_root: str = "this checkout", dates: list[str] | None = None) -> str:
    """OUT/explore_main_job_speed.json and .md: every run, then each variant's mean over its seeds.
    ``before_root``: the name of the checkout that ran ``before`` (``_checkout_name``)."""
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table

    rooms = sorted({r for row in rows for r in (row.get("room_shares") or {})})
    uniform = uniform_room_shares()
    tv = {id(r): distance_to_uniform(r["room_shares"], uniform) for r in rows if r.get("room_shares")}
    date = " to ".join(sorted(set(dates))) if dates else time.strftime("%Y-%m-%d")
    write_json(os.path.join(out, "explore_main_job_speed.json"),
               {"device": device_name(), "date": date, "load_average": load, "before_from": before_label,
                "before_root": before_root, "uniform_room_shares": uniform,
                "distance_to_uniform": [tv.get(id(r)) for r in rows], "rows": rows}, sort_keys=True)
    # the reference: `before` where it ran, else the first variant of the call
    ref = "before" if any(r["variant"] == "before" for r in rows) else rows[0]["variant"]
    before = {r["seed"]: r["wall_s"] for r in rows if r["variant"] == ref and "wall_s" in r}
    header = ["settings", "seed", "wall s", "fit s", "score s", "simulation s", *[f"share {r}" for r in rooms],
              "distance to uniform", f"x faster than {ref} (same seed)"]
    table = [[r["variant"], r["seed"], r.get("wall_s"), r.get("fit_s"), r.get("score_s"), r.get("sim_s"),
              *[(r.get("room_shares") or {}).get(x) for x in rooms], tv.get(id(r), ""),
              before[r["seed"]] / r["wall_s"] if r["seed"] in before and r.get("wall_s") else ""] for r in rows]
    means = []
    for name in dict.fromkeys(r["variant"] for r in rows):
        done = [r for r in rows if r["variant"] == name and "wall_s" in r]
        if done:
            shares = [[r["room_shares"][x] for r in done] for x in rooms] + [[tv[id(r)] for r in done]]
            means.append([name, len(done), float(np.mean([r["wall_s"] for r in done])),
                          float(np.mean([r["fit_s"] for r in done])),
                          *[f"{np.mean(v):.3f} ({min(v):.3f} to {max(v):.3f})" for v in shares]])
    # The distance's mean against before's, in standard errors of the difference (Welch): whether six seeds
    # tell two settings' spread apart.
    base = [tv[id(r)] for r in rows if r["variant"] == ref and id(r) in tv]
    for m in means:
        other = [tv[id(r)] for r in rows if r["variant"] == m[0] and id(r) in tv]
        se = (np.var(base, ddof=1) / len(base) + np.var(other, ddof=1) / len(other)) ** 0.5 \
            if len(base) > 1 and len(other) > 1 else 0.0
        m.append(f"{(np.mean(other) - np.mean(base)) / se:+.1f}" if se > 0 and m[0] != ref else "")
    md = (f"# The main job before and after: {device_name()}, {date}\n\n"
          f"`chronogem explore` (the maze, K = 4, T = 1000; N and the density as each variant says), run after run in "
          f"{'one call' if calls == 1 else f'{calls} calls (merged by --merge)'}, the variants "
          f"taking turns within each seed; `before` run from {before_label}. Load average (1, 5, 15 min) before "
          f"each run and after the last: {load}.\n\n"
          + markdown_table(header, table) + "\n\nMean over the seeds (room shares: mean, then lowest to highest):\n\n"
          + markdown_table(["settings", "runs", "wall s", "fit s", *[f"share {r}" for r in rooms], "distance to uniform",
                            f"distance, against {ref} (standard errors)"], means)
          + f"\n\nDistance to uniform: the total-variation distance between a run's room shares and those of a "
          f"uniform spread over the free space ({', '.join(f'{k} {v:.3f}' for k, v in uniform.items())}).\n\n"
          + "\n".join(f"- {n}: `{' '.join(VARIANTS[n])}`" for n in dict.fromkeys(r["variant"] for r in rows)) + "\n")
    write_atomic(os.path.join(out, "explore_main_job_speed.md"), md)
    return md


def merge(folders: list[str], out: str) -> str:
    """OUT's report over the rows of earlier calls (each folder's explore_main_job_speed.json), which must
    share the device and the ``before`` checkout and not repeat a variant at a seed."""
    calls = [json.load(open(os.path.join(f, "explore_main_job_speed.json"))) for f in folders]
    for key in ("device", "before_from", "before_root"):
        if len({c.get(key) for c in calls}) > 1:
            raise SystemExit(f"--merge: the calls differ in {key}: {sorted({str(c.get(key)) for c in calls})}")
    rows = [r for c in calls for r in c["rows"]]
    runs = [(r["variant"], r["seed"]) for r in rows]
    if len(set(runs)) < len(runs):
        raise SystemExit("--merge: a variant appears twice at one seed")
    os.makedirs(out, exist_ok=True)
    return report(rows, [x for c in calls for x in c["load_average"]], out, calls[0].get("before_from", "this checkout"),
                  len(calls), calls[0].get("before_root", "(not recorded)"), [c["date"] for c in calls])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="benchmarks/results/explore_main_job_speed_cpu")
    p.add_argument("--variants", nargs="+", default=["before", "two_epochs"], choices=list(VARIANTS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--before-root", default=ROOT, help="the checkout that runs the before variant (default: this one)")
    p.add_argument("--before-label", default="this checkout",
                   help="what --before-root holds, for the report (e.g. the revision it was archived from)")
    p.add_argument("--merge", nargs="+", metavar="DIR",
                   help="run nothing: one report in OUT of the rows of earlier calls' OUT folders (their seeds apart)")
    args = p.parse_args()
    if args.merge:
        print(merge(args.merge, args.out))
        return
    args.before_root = os.path.abspath(args.before_root)
    if not os.path.isfile(os.path.join(args.before_root, "chronogem", "cli.py")):
        p.error(f"--before-root {args.before_root}: no chronogem/cli.py there")
    os.makedirs(args.out, exist_ok=True)
    load = [os.getloadavg()]
    rows = []
    for seed in args.seeds:
        for name in args.variants:
            rows.append(run(name, seed, args.out, args.before_root if name == "before" else ROOT))
            load.append(os.getloadavg())
            print(json.dumps({k: rows[-1].get(k) for k in ("variant", "seed", "wall_s", "fit_s", "score_s",
                                                            "room_shares", "error")}), flush=True)
            # after every run: a cut call keeps its rows
            md = report(rows, load, args.out, args.before_label, before_root=_checkout_name(args.before_root))
    print(md)


if __name__ == "__main__":
    main()
