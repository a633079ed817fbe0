"""ChronoGEM's weight rule on one body: variants of `chronogem explore` x seeds, the same budget each, every
final set measured on the joint coordinates (``Env.coordinates``) by both entropy estimators (the held-out
bound, and the k-NN estimate at k = 3 and k = 20) and grid coverage of the root, beside the step-by-step
record (ESS, the weights' exponent beta, distinct survivors), and the k-NN estimate of the set thinned to
one state per final parent.

    python studies/weight_rule.py --env hopper --seeds 0 1 --variants ess_half coords_exact coords_exact_slow \
        --out benchmarks/results/weight_rule_cpu/hopper

Every variant starts from ``BASE`` (the CPU comparison's sizes: N = 1024, K = 4, T = 128, a 4 x 64 zuko NSF
at lr 1e-3, minibatch 256, one epoch a step). Each run's own folder (goals, log, summary) goes to
OUT/runs/VARIANT_seedS, and is reused when it holds a finished run. Writes OUT/weight_rule.json, .md and
.png (the ESS of every step, one line per run), with the rows of an earlier call's other variants kept.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

N, K, T = 1024, 4, 128  # the study's sizes: every variant's and the random walk's budget is N * K * T
BASE = ["--num-states", str(N), "--branching", str(K), "--horizon", str(T), "--density-hparams",
        "hidden_features=64,num_layers=4,backend=zuko", "--lr", "1e-3", "--batch-size", "256"]
MULTINOMIAL = ["--resampling", "multinomial"]  # the paper's N independent draws
VARIANTS: dict[str, list[str]] = {
    # density on the observations, weights tempered to an ESS of half the candidates, N independent draws
    # (every variant spells its weight rule and resampling out, so that a change of ExplorerConfig's
    # defaults does not move it)
    "ess_half": ["--min-ess-fraction", "0.5", *MULTINOMIAL],
    "coords_tempered": ["--density-on", "coordinates", "--min-ess-fraction", "0.5", *MULTINOMIAL],
    "coords_exact": ["--density-on", "coordinates", "--min-ess-fraction", "none", *MULTINOMIAL],  # the paper's
    "coords_exact_slow": ["--density-on", "coordinates", "--min-ess-fraction", "none", "--lr", "3e-5",
                          *MULTINOMIAL],  # the paper's 1/density and its flow's learning rate
    "coords_capped": ["--density-on", "coordinates", "--min-ess-fraction", "none", "--max-log-weight-ratio", "3",
                      "--resampling", "systematic"],  # the maze's rule
    "coords_exact_systematic": ["--density-on", "coordinates", "--min-ess-fraction", "none", "--resampling",
                                "systematic"],
    "coords_capped_multinomial": ["--density-on", "coordinates", "--min-ess-fraction", "none",
                                  "--max-log-weight-ratio", "3", *MULTINOMIAL],  # the cap without systematic
    "ess_quarter": ["--min-ess-fraction", "0.25", *MULTINOMIAL],  # the same tempering to other ESS targets
    "ess_three_quarters": ["--min-ess-fraction", "0.75", *MULTINOMIAL],
    # the same with systematic resampling, the bodies' default: near-flat weights over a parent's K adjacent
    # children, N evenly spaced picks take about one child each, where N independent draws leave families
    "ess_three_quarters_systematic": ["--min-ess-fraction", "0.75", "--resampling", "systematic"],
}
# The baseline every variant should beat: N * K walks of T uniform random steps (the same N * K * T
# interactions), as `chronogem compare`'s random walk; measured on as many states as ess_half's fewest
# distinct final states, since the k-NN estimate of ChronoGEM's sets is read at that size.
RANDOM_WALK = "random_walk"
REFERENCE = "ess_half"  # whose fewest distinct states and final parents the random walk is measured at


def explore(env: str, variant: str, seed: int, out: str) -> tuple[str, float | None]:
    """Run one variant (or reuse its finished folder); returns the folder and this call's wall seconds."""
    folder = os.path.join(out, "runs", f"{variant}_seed{seed}")
    if os.path.exists(os.path.join(folder, "summary.json")):
        return folder, None
    cmd = [sys.executable, "-m", "chronogem.cli", "explore", "--env", env, "--seed", str(seed), "--no-progress",
           "--log-every", "0", "--overwrite", "--out", folder, *BASE, *VARIANTS[variant]]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{variant} seed {seed} failed: {(proc.stderr or proc.stdout).strip().splitlines()[-1:]}")
    return folder, time.perf_counter() - t0


def random_walk(env_name: str, seed: int, out: str) -> str:
    """Run the random-walk baseline at the study's budget (or reuse its finished folder); returns the folder."""
    folder = os.path.join(out, "runs", f"{RANDOM_WALK}_seed{seed}")
    if os.path.exists(os.path.join(folder, "summary.json")):
        return folder
    from chronogem.files import write_json
    from chronogem import envs
    from chronogem.baselines import RandomWalkConfig, random_walk_goals, save_random_walk

    config = RandomWalkConfig(horizon=T, seed=seed)
    env = envs.make(env_name)
    t0 = time.perf_counter()
    state, info = random_walk_goals(env, config, interactions=N * K * T)
    os.makedirs(folder, exist_ok=True)
    save_random_walk(os.path.join(folder, "goals.npz"), env_name, state, config)
    write_json(os.path.join(folder, "summary.json"), {"wall_s": time.perf_counter() - t0,
                                                      "interactions": info["interactions"]}, sort_keys=True)
    return folder


def steps_record(folder: str) -> dict[str, Any]:
    """The step-by-step record of a run's log.jsonl, summarised: ESS median and the share of steps below 2,
    the median spread of the candidates' log-densities, the exponent's median, distinct survivors (median over steps, and at the last step)."""
    with open(os.path.join(folder, "log.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    ess = np.array([r["ess"] for r in rows])
    spread = [r["log_prob_std"] for r in rows if "log_prob_std" in r]  # logged since 2026-12-17
    return {"ess": ess.tolist(), "ess_median": float(np.median(ess)), "ess_below_2": float(np.mean(ess < 2)),
            "log_prob_std_median": float(np.median(spread)) if spread else None,
            "beta_median": float(np.median([r["exponent"] for r in rows])),
            "distinct_median": float(np.median([r["distinct"] for r in rows])), "distinct_last": rows[-1]["distinct"]}


def measured(folder: str, env_name: str, num_states: int | None = None,
             families: int | None = None) -> dict[str, Any]:
    """Both estimators and grid coverage on the joint coordinates of the run's final states, and the k-NN
    estimate (k = 3) of the set thinned to one state per final parent (siblings share a parent: a family
    of near-copies is one nearest-neighbour pair of almost no distance), beside the same estimate of a
    random subset of its distinct states of the same size (what the thinning's smaller size alone does).
    ``num_states``: at most that many distinct states are measured (None: all of them). A set without
    ancestry (the random walk: each walk its own family) is thinned alike to a random ``families`` of its
    distinct states, if given."""
    import torch

    from chronogem import envs, metrics
    from chronogem.compare import CompareConfig, goal_coordinates, measure
    from chronogem.dataset import distinct_rows, load_goals

    goals = load_goals(os.path.join(folder, "goals.npz"), env=env_name, with_ancestry=True)
    env = envs.make(env_name, **dict(goals.meta.get("env_overrides") or {}))
    try:
        got = measure(goals, env, env_name, CompareConfig(env=env_name), num_states)
        knn20 = metrics.knn_entropy(torch.as_tensor(got["coords"]), k=20).entropy
    except ValueError as err:  # a population collapsed to a few states has no entropy to estimate
        return {"num_distinct": len(distinct_rows(goals.obs)), "entropy": None, "entropy_knn": None,
                "entropy_knn20": None, "collapsed": str(err)[:120]}
    keep = ("num_distinct", "measured_states", "entropy", "entropy_knn", "grid_occupied", "grid_occupied_fraction")
    record = {**{k: got[k] for k in keep if k in got}, "entropy_knn20": knn20}
    coords = torch.as_tensor(goal_coordinates(goals, env))
    distinct = distinct_rows(coords)
    shuffled = distinct[torch.randperm(len(distinct), generator=torch.Generator().manual_seed(0))]
    if goals.ancestry is None and families:
        record.update(num_parents=families, entropy_knn_thinned=metrics.knn_entropy(coords[shuffled[:families]], k=3).entropy)
    elif goals.ancestry is not None:
        parents = distinct_rows(goals.ancestry["parents"][-1])  # the first child of each final parent
        same = shuffled[:len(parents)]
        record.update(num_parents=len(parents),
                      entropy_knn_thinned=metrics.knn_entropy(coords[parents], k=3).entropy,
                      entropy_knn_same_size=metrics.knn_entropy(coords[same], k=3).entropy)
    return record


def report(rows: list[dict[str, Any]], out: str, env_name: str) -> None:
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table
    from chronogem import plots

    write_json(os.path.join(out, "weight_rule.json"), {"env": env_name, "device": device_name(), "base": BASE,
                                                       "variants": VARIANTS, "rows": rows}, sort_keys=True)
    keys = ["variant", "seed", "ess_median", "ess_below_2", "log_prob_std_median", "beta_median", "distinct_median", "distinct_last",
            "num_distinct", "measured_states", "entropy", "entropy_knn", "entropy_knn20", "num_parents", "entropy_knn_thinned",
            "entropy_knn_same_size", "grid_occupied", "wall_s"]
    header = ["variant", "seed", "ESS median", "steps with ESS < 2", "log-density std (median)", "beta median", "distinct survivors (median)",
              "distinct survivors (last)", "distinct final states", "states measured", "entropy bound", "k-NN (k=3)", "k-NN (k=20)",
              "final parents", "k-NN (k=3), one per parent", "k-NN (k=3), as many at random",
              "grid cells occupied", "wall s"]
    md = (f"# ChronoGEM's weight rule on {env_name}: {device_name()}, {time.strftime('%Y-%m-%d')}\n\n"
          f"`chronogem explore --env {env_name} {' '.join(BASE)}` with each variant's options (weight_rule.json: "
          "`variants`); entropies in nats on the joint coordinates.\n\n"
          + markdown_table(header, [[r.get(k, "") for k in keys] for r in rows]) + "\n")
    write_atomic(os.path.join(out, "weight_rule.md"), md)
    plt = plots.pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for r in rows:
        if "ess" not in r:  # the random walk has no weights
            continue
        ax.semilogy(np.arange(1, len(r["ess"]) + 1), r["ess"], label=f"{r['variant']} seed {r['seed']}", lw=1)
    ax.set_xlabel("step"), ax.set_ylabel("ESS of the weights"), ax.legend(fontsize=7)
    ax.set_title(f"ChronoGEM's weight rule on {env_name}: ESS per step ({device_name()})")
    plots.save_png(os.path.join(out, "weight_rule.png"), fig)


def kept_rows(path: str, variants: list[str]) -> list[dict[str, Any]]:
    """The rows of an earlier report at ``path`` (none if there is none) of the variants this call does not
    measure: a call for some variants adds to the study instead of replacing it. (The random walk's rows
    are measured at its reference's size, so a call that measures either measures both.)"""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        rows = json.load(f)["rows"]
    dropped = set(variants) | ({REFERENCE, RANDOM_WALK} if {REFERENCE, RANDOM_WALK} & set(variants) else set())
    return [r for r in rows if r["variant"] not in dropped]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=[*VARIANTS, RANDOM_WALK],
                   help=f"variants of `chronogem explore`, and {RANDOM_WALK} (the baseline; after ess_half)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--out", required=True)
    args = p.parse_args()
    os.makedirs(args.out, exist_ok=True)
    kept = kept_rows(os.path.join(args.out, "weight_rule.json"), args.variants)
    rows: list[dict[str, Any]] = []
    for variant in args.variants:
        for seed in args.seeds:
            if variant == RANDOM_WALK:
                folder, steps = random_walk(args.env, seed, args.out), {}
                reference = [r for r in rows if r["variant"] == REFERENCE and r.get("num_parents")]
                size = min(r["num_distinct"] for r in reference) if reference else None
                families = min(r["num_parents"] for r in reference) if reference else None
            else:
                folder, _ = explore(args.env, variant, seed, args.out)
                steps, size, families = steps_record(folder), None, None
            with open(os.path.join(folder, "summary.json")) as f:
                wall = json.load(f)["wall_s"]  # the run's own, also for a folder reused
            rows.append({"variant": variant, "seed": seed, "wall_s": wall, **steps,
                         **measured(folder, args.env, size, families)})
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "ess"}), flush=True)
            report(kept + rows, args.out, args.env)  # after every run: a cut study keeps its rows


if __name__ == "__main__":
    main()
