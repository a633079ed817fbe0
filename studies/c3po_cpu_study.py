"""C3PO learning A/Bs on a CPU: arms (C3PO settings changed over the CPU recipe) x seeds, each trained with
``c3po train``, then measured the same way: success-vs-eps on the run's own held-out goals.

    python studies/c3po_cpu_study.py --goals benchmarks/results/explore_scale_hopper_gpu_tempered_goals.npz \\
        --arms recipe velocity relabel tie paper_ratio --seeds 0 1 --steps 1000000 --out runs/c3po_ab
    python studies/c3po_cpu_study.py ... --base observe_velocity=true --arms ...   # a later round

Resumable: a finished run (its ``done.json``) is kept, an interrupted one resumes from its checkpoint (replay
included), so the same command continues a study that was cut off. Each run trains with the CPU defaults
(``c3po.CPU_DEFAULTS``), then ``--base``, then its arm, the seed (which also draws the run's train/eval split)
and ``--steps``. Its policy is then evaluated on the run's 128 held-out goals: one episode of 128 steps per
goal from each of 3 env seeds, deterministic actions, success at eps on ``c3po.eps_grid("hopper")`` (1e-3 to
10), and the AUC over log eps.

Writes OUT/study.json (every run: config changes, final curriculum, success at 1 / 0.25 / 0.1, AUC, time),
OUT/study.md (per run and per arm), OUT/success_curves.png (success vs eps per arm, mean over seeds) and
OUT/training.png (eps and the running success rate against env steps, every run).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Arms: C3PO settings (flat names, as `c3po train` takes them) over the recipe (and --base). Values as the command line takes them.
ARMS: dict[str, dict[str, str]] = {
    "recipe": {},
    "velocity": {"observe_velocity": "true"},
    "relabel": {"relabel_success": "true"},
    "tie": {"tie_goal_norm": "true"},
    "paper_ratio": {"updates_per_step": "16"},  # 32 updates per 1024 transitions, as the paper
    "narrow": {"hidden": "128,128", "updates_per_step": "8"},  # cheaper updates, twice as many
    "eps_half": {"initial_eps": "0.5"},
    "window_256": {"success_window": "256"},
}
SUMMARY_EPS = (1.0, 0.25, 0.1)


def _flags(settings: dict[str, str]) -> list[str]:
    out = []
    for name, value in settings.items():
        option = "--" + name.replace("_", "-")
        if value.lower() in ("true", "false"):
            out.append(option if value.lower() == "true" else "--no-" + name.replace("_", "-"))
        else:
            out += [option, value]
    return out


def train_run(run: str, env: str, goals: str, settings: dict[str, str], seed: int, steps: int) -> float:
    """Train (or resume) one run with ``c3po train``; returns the wall seconds of this call."""
    resume = os.path.exists(os.path.join(run, "checkpoint.pt"))
    cmd = [sys.executable, "-m", "c3po.cli", "train", "--env", env, "--goals", goals, "--out", run, "--steps",
           str(steps), "--seed", str(seed), "--no-progress", "--no-tensorboard", *(["--resume"] if resume else []),
           *_flags(settings)]
    t0 = time.perf_counter()
    with open(run + ".log", "a") as log:
        log.write(f"$ {' '.join(cmd)}\n")
        log.flush()
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    if proc.returncode:
        raise SystemExit(f"{run}: c3po train exited {proc.returncode} (see {run}.log)")
    return time.perf_counter() - t0


def evaluate_run(run: str, env_name: str, goals: str) -> dict[str, Any]:
    """The run's policy on its own held-out goals (module docstring)."""
    import numpy as np

    from c3po import eps_grid, evaluate_policy, load_policy
    from c3po.train import goal_split, read_checkpoint_config
    from chronogem import envs

    config = read_checkpoint_config(run)
    _, eval_goals, overrides = goal_split(env_name, goals, config)
    env = envs.make(env_name, **overrides)
    eps = eps_grid(env_name)
    result = evaluate_policy(load_policy(run), env, eval_goals, config.episode_length, (0, 1, 2), eps)
    at = {f"success@{e:g}": float(np.mean(result["min_distance"] < e)) for e in SUMMARY_EPS}
    return {"eps_grid": eps.tolist(), "curve_mean": result["curve_mean"].tolist(), "auc": float(result["auc_mean"]),
            "auc_std": float(result["auc_std"]), **at}


def final_metrics(run: str) -> dict[str, float]:
    """The last metrics row of a run: env steps, eps, anneals, running success, time, speed."""
    import numpy as np

    with open(os.path.join(run, "metrics.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    last = rows[-1]
    speeds = [float(r["env_steps_per_s"]) for r in rows[1:] if r.get("env_steps_per_s")]
    return {"env_steps": int(float(last["env_steps"])), "eps": float(last["eps"]), "anneals": int(float(last["anneals"])),
            "success_rate_running": float(last["success_rate_running"]), "time_s": float(last["time_s"]),
            "env_steps_per_s": float(np.median(speeds)) if speeds else math.nan}


def _mean(values: list[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def report(out: str, runs: list[dict[str, Any]], title: str) -> None:
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table
    from chronogem.files import save_png
    from chronogem.plots import pyplot

    write_json(os.path.join(out, "study.json"), {"device": device_name(), "runs": runs}, sort_keys=True)
    cols = ["arm", "seed", "env_steps", "eps", "anneals", "success_rate_running", "success@1", "success@0.25",
            "success@0.1", "auc", "env_steps_per_s", "time_s"]
    per_run = [[r.get(c, "") for c in cols] for r in runs]
    arms = list(dict.fromkeys(r["arm"] for r in runs))
    per_arm = [[a, len([r for r in runs if r["arm"] == a])] + [_mean([r.get(c) for r in runs if r["arm"] == a])
                                                              for c in cols[2:]] for a in arms]
    md = [f"# {title}\n", f"Device: {device_name()}. Each run: `c3po train` with the CPU defaults, the study's base "
          f"and its arm; evaluated on its own 128 held-out goals, 3 env seeds, deterministic actions. success@e: "
          f"fraction of (goal, seed) episodes whose smallest squared distance was below e; AUC over log eps from "
          f"1e-3 to 10.\n", "## Per arm (mean over seeds)\n",
          markdown_table(["arm", "runs"] + cols[2:], per_arm), "## Per run\n", markdown_table(cols, per_run)]
    md.append("## Arms\n\n" + "\n".join(f"- `{r['arm']}`: {r['settings'] or 'the recipe'}"
                                        for r in {r['arm']: r for r in runs}.values()) + "\n")
    write_atomic(os.path.join(out, "study.md"), "\n".join(md))

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, a in enumerate(arms):
        curves = [r["curve_mean"] for r in runs if r["arm"] == a and r.get("curve_mean")]
        if curves:
            mean = [sum(c[k] for c in curves) / len(curves) for k in range(len(curves[0]))]
            ax.plot(runs[0]["eps_grid"], mean, color=f"C{i}", label=f"{a} (AUC {_mean([r['auc'] for r in runs if r['arm'] == a]):.2f})")
    ax.set_xscale("log"), ax.set_ylim(-0.02, 1.02), ax.set_xlabel("eps (squared distance, m^2)")
    ax.set_ylabel("held-out goals reached"), ax.legend(fontsize=8), ax.set_title(title, fontsize=9)
    save_png(os.path.join(out, "success_curves.png"), fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, a in enumerate(arms):
        for r in (r for r in runs if r["arm"] == a):
            with open(os.path.join(r["run"], "metrics.csv"), newline="") as f:
                rows = list(csv.DictReader(f))
            x = [float(row["env_steps"]) for row in rows]
            style = dict(color=f"C{i}", lw=1.2, ls="-" if r["seed"] == runs[0]["seed"] else "--")
            axes[0].plot(x, [float(row["eps"]) for row in rows], label=f"{a} s{r['seed']}", **style)
            axes[1].plot(x, [float(row["success_rate_running"]) for row in rows], **style)
    axes[0].set_yscale("log"), axes[0].set_ylabel("curriculum eps"), axes[0].legend(fontsize=7, ncol=2)
    axes[1].set_ylabel("running success rate (at the current eps)"), axes[1].set_ylim(-0.02, 1.02)
    for ax in axes:
        ax.set_xlabel("env steps")
    fig.suptitle(title, fontsize=9)
    save_png(os.path.join(out, "training.png"), fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--goals", required=True, help="goal set every run trains on")
    p.add_argument("--arms", nargs="+", default=["recipe", "velocity", "relabel", "tie"], choices=sorted(ARMS))
    p.add_argument("--base", default="", help="NAME=VALUE,... C3PO settings under every arm (a later round)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--steps", type=int, default=1_000_000, help="env steps per run")
    p.add_argument("--out", required=True)
    p.add_argument("--title", default="C3PO A/B on hopper, CPU")
    p.add_argument("--report-only", action="store_true", help="train nothing: the report of the finished runs")
    args = p.parse_args()
    base = dict(item.split("=", 1) for item in filter(None, args.base.split(",")))
    os.makedirs(args.out, exist_ok=True)
    runs = []
    for arm in args.arms:
        settings = {**base, **ARMS[arm]}
        for seed in args.seeds:
            run = os.path.join(args.out, f"{arm}_seed{seed}")
            done = os.path.join(run, "done.json")
            if not os.path.exists(done) and args.report_only:
                continue
            if not os.path.exists(done):
                print(f"[{time.strftime('%H:%M:%S')}] {arm} seed {seed}: training", flush=True)
                train_run(run, args.env, args.goals, settings, seed, args.steps)
                from chronogem.files import write_json

                write_json(done, {"settings": settings, "seed": seed, **evaluate_run(run, args.env, args.goals)}, sort_keys=True)
            record = json.load(open(done))
            runs.append({"arm": arm, "seed": seed, "run": run, "settings": settings, **final_metrics(run), **record})
            print(f"[{time.strftime('%H:%M:%S')}] {arm} seed {seed}: eps {runs[-1]['eps']:.3g}, success@0.25 "
                  f"{runs[-1]['success@0.25']:.2f}, AUC {runs[-1]['auc']:.3f}", flush=True)
            report(args.out, runs, args.title)


if __name__ == "__main__":
    main()
