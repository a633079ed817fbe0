"""The cross-validation report (``table.md``, ``success_curves.png``, ``ewga.png``, ``results.json``) and the
pictures of C3PO runs: success-vs-eps curves, EWGA bars, training curves."""

from __future__ import annotations

import csv
import json
import math
import os
from typing import Any, Mapping, Sequence

import numpy as np

from chronogem.files import write_text
from chronogem.files import save_png
from chronogem.plots import pyplot
from chronogem.report import markdown_table, pm


def _jsonable(x: Any) -> Any:
    """Plain JSON values of numpy arrays, numbers and containers; NaN and inf become null (JSON has none)."""
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _jsonable(x.item())
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def report_table(results: dict[str, Any]) -> str:
    """The markdown report: the AUC matrix (rows: policies, columns: evaluation sets) with the EWGA of
    each policy, then each set's entropy and weight."""
    sets, names = results["eval_sets"], results["policies"]
    a, s = np.asarray(results["auc"]), np.asarray(results["auc_std"])
    rows = [[n, *(pm(a[i, j], s[i, j]) for j in range(len(sets))), pm(results["ewga"][i], results["ewga_std"][i])]
            for i, n in enumerate(names)]
    rows.append(["entropy (nats)", *(f"{results['entropy'][x]:.3g}" for x in sets), ""])
    rows.append(["weight e^H / sum e^H", *(f"{w:.3g}" for w in results["entropy_weights"]), ""])
    lines = markdown_table(["policy \\ evaluation set", *sets, "EWGA"], rows).splitlines()
    eps = np.asarray(results["eps"])
    cfg = results["config"]
    entropy = cfg["entropy"]
    return (f"# C3PO cross-validation on {results['env']}\n\n"
            f"Each policy on each evaluation set: one episode of {results['episode_length']} steps per goal and seed "
            f"(seeds {results['seeds']}), from the env's reset distribution, deterministic actions. Success at eps: "
            f"the smallest squared distance max_i ||b_i - g_i||^2 reached is below eps. AUC: area under the success "
            f"curve over log(eps) on {len(eps)} thresholds from {eps[0]:g} to {eps[-1]:g}, divided by the grid's "
            f"log-width (1: every goal reached within {eps[0]:g}). Mean ± standard deviation over seeds. "
            f"EWGA = sum_s e^H(s) AUC(policy, s) / sum_s e^H(s), H the entropy upper bound of the set's "
            f"{'evaluation goals' if cfg['entropy_of'] == 'eval' else 'goal file'}"
            f"{' on the joint coordinates' if cfg.get('entropy_on') == 'coordinates' else ''} (held-out cross-entropy of a "
            f"{entropy['density']} fitted on {entropy['train_fraction']:.0%} of them, one model for every set).\n\n"
            f"Goals per set: {', '.join(f'{k} {v}' for k, v in results['num_goals'].items())}.\n\n"
            + "\n".join(lines) + "\n")


def plot_success_curves(path: str, results: dict[str, Any]) -> None:
    """The paper's cross-validation figure: one panel per evaluation set, one line per policy (mean over
    seeds, the band one standard deviation), success against eps on a log axis."""
    plt = pyplot()
    sets, names = results["eval_sets"], results["policies"]
    eps = np.asarray(results["eps"])
    mean, std = np.asarray(results["curve_mean"]), np.asarray(results["curve_std"])
    cols = min(len(sets), 4)
    rows = -(-len(sets) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols + 0.4, 3.2 * rows), squeeze=False, sharey=True)
    for j, s in enumerate(sets):
        ax = axes[j // cols][j % cols]
        for i, n in enumerate(names):
            ax.plot(eps, mean[i, j], lw=1.6, color=f"C{i}", label=f"{n} (AUC {results['auc'][i, j]:.2f})")
            ax.fill_between(eps, np.clip(mean[i, j] - std[i, j], 0, 1), np.clip(mean[i, j] + std[i, j], 0, 1),
                            color=f"C{i}", alpha=0.2, lw=0)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"eval set {s} (H = {results['entropy'][s]:.3g} nats)", fontsize=9)
        ax.set_xlabel("eps (squared distance)")
        ax.legend(fontsize=7, loc="upper left")
    for j in range(len(sets), rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    for r in range(rows):
        axes[r][0].set_ylabel("success rate")
    fig.suptitle(f"{results['env']}: success within eps, {results['episode_length']}-step episodes", fontsize=10)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


def plot_ewga(path: str, results: dict[str, Any]) -> None:
    """The paper's EWGA figure: one bar per policy, the error bar one standard deviation over seeds."""
    plt = pyplot()
    names = results["policies"]
    fig, ax = plt.subplots(figsize=(max(3.5, 1.0 * len(names) + 1.5), 3.6))
    ax.bar(range(len(names)), results["ewga"], yerr=results["ewga_std"], capsize=4,
           color=[f"C{i}" for i in range(len(names))])
    ax.set_xticks(range(len(names)), names)
    ax.set_ylim(0, 1)
    ax.set_ylabel("EWGA (entropy-weighted AUC)")
    ax.set_title(f"{results['env']}: Entropy Weighted Goal Achievement", fontsize=9)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


def read_training_metrics(run: str) -> dict[str, np.ndarray]:
    """The columns of a C3PO run's ``metrics.csv`` (``run``: the run folder or the file) as float arrays,
    empty cells as NaN. A missing or unreadable file is a clear error."""
    file = run if run.endswith(".csv") else os.path.join(run, "metrics.csv")
    try:
        with open(file, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise FileNotFoundError(f"{file}: no C3PO training metrics ({err.strerror})") from err
    if not rows or "env_steps" not in rows[0]:
        raise ValueError(f"{file}: not a C3PO metrics file (no rows, or no env_steps column)")
    return {k: np.asarray([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows]) for k in rows[0]}


def plot_training_curves(path: str, runs: Mapping[str, str], title: str = "C3PO training",
                         eval_eps: Sequence[str] | None = None, running: bool = True) -> None:
    """Success rate (running, and the periodic evaluations at fixed eps where logged) and the curriculum's
    eps against environment steps, one colour per run (``runs``: name -> run folder). ``eval_eps`` (e.g.
    ``["0.1"]``) keeps those evaluations only, ``running=False`` leaves the running rate out: an A/B of
    several runs stays readable."""
    plt = pyplot()
    fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(10, 3.6))
    for i, (name, run) in enumerate(runs.items()):
        m = read_training_metrics(run)
        steps = m["env_steps"]
        dots = "." if len(steps) < 30 else None  # a short run is a few points: show them
        if running:
            ax_s.plot(steps, m["success_rate_running"], color=f"C{i}", lw=1.4, marker=dots,
                      label=f"{name}: running (at eps)")
        cols = [k for k in m if k.startswith("eval_success@") and (eval_eps is None or k.split("@")[1] in eval_eps)]
        for j, col in enumerate(cols):
            ok = ~np.isnan(m[col])
            if ok.any():
                ax_s.plot(steps[ok], m[col][ok], color=f"C{i}", lw=1.0, ls=("--", ":", "-.")[j % 3],
                          marker=".", label=f"{name}: eval, eps = {col.split('@')[1]}")
        ax_e.plot(steps, m["eps"], color=f"C{i}", lw=1.4, marker=dots, label=name)
    ax_s.set_xlabel("environment steps")
    ax_s.set_ylabel("success rate")
    ax_s.set_ylim(-0.02, 1.02)
    ax_s.legend(fontsize=6)
    ax_e.set_xlabel("environment steps")
    ax_e.set_ylabel("curriculum eps (squared distance)")
    ax_e.set_yscale("log")
    ax_e.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


REPORT_FILES = ("table.md", "success_curves.png", "ewga.png", "results.json")


def write_report(out: str, results: dict[str, Any]) -> None:
    """Write ``out/table.md`` (``report_table``), ``out/success_curves.png``, ``out/ewga.png`` and
    ``out/results.json`` (everything in ``results``, arrays as lists, NaN as null), each atomically."""
    os.makedirs(out, exist_ok=True)
    write_text(os.path.join(out, "results.json"), json.dumps(_jsonable(results), indent=1) + "\n")
    write_text(os.path.join(out, "table.md"), report_table(results))
    plot_success_curves(os.path.join(out, "success_curves.png"), results)
    plot_ewga(os.path.join(out, "ewga.png"), results)
