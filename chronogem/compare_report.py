"""What ``chronogem compare`` reports: per-method means and spreads over seeds, the paper's ordering
verdict, and the table and pictures of a comparison folder."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np

from chronogem import envs, plots
from chronogem.files import write_json, write_text
from chronogem.report import device_name, markdown_table, pm



def _mean_std(values: list[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))], np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def summarize(config: Any, records: dict[str, list[dict]], budget: int,
              measured_states: int) -> dict[str, Any]:
    """Mean and spread (sample standard deviation over seeds) of each metric per method, and the ordering
    of the methods by mean entropy; ``measured_states``: how many states of each set were measured."""
    keys = ["entropy", "entropy_knn", "num_distinct", "grid_occupied", "grid_kl_to_uniform_occupied", "root_spread",
            "run_wall_s"]
    spec = envs.spec(config.env)
    if spec.rooms:
        keys += ["free_visited_fraction", "free_kl_to_uniform"]
    if spec.planar:
        keys += ["x_occupied"]
    methods = {}
    for method, recs in records.items():
        row = {k: _mean_std([r.get(k) for r in recs]) for k in keys}
        if spec.rooms:
            rooms = sorted({name for r in recs for name in r["room_shares"]})
            row["room_shares"] = {name: _mean_std([r["room_shares"][name] for r in recs]) for name in rooms}
        methods[method] = row
    order = sorted(methods, key=lambda m: -methods[m]["entropy"][0])
    knn = [r.get("entropy_knn") for recs in records.values() for r in recs]
    order_knn = (sorted(methods, key=lambda m: -methods[m]["entropy_knn"][0])
                 if all(v is not None for v in knn) else None)
    # Bounds over different coordinates (a set constant where another varies) do not compare: say so.
    dims = sorted({r.get("entropy_dims") for recs in records.values() for r in recs} - {None})
    verdicts = {}
    for key in ("entropy", "entropy_knn"):
        per_seed = {m: [r.get(key) for r in recs] for m, recs in records.items()}
        if {"chronogem", "random"} <= set(per_seed) and all(v is not None for vs in per_seed.values() for v in vs):
            verdicts[key] = paper_ordering(per_seed)
    devices = run_devices(records)
    return {"env": config.env, "device": devices_text(devices), "run_devices": devices,
            "report_device": device_name(), "seeds": config.seeds, "interactions_per_method": budget,
            "entropy_model": dataclasses.asdict(config.entropy), "methods": methods,
            "ordering_by_entropy": order, "ordering_by_knn_entropy": order_knn,
            "estimators_agree_on_ordering": None if order_knn is None else order == order_knn,
            "paper_ordering": verdicts.get("entropy"), "paper_ordering_knn": verdicts.get("entropy_knn"),
            "coordinates": sorted({r.get("coordinates", "observations") for recs in records.values() for r in recs}),
            "degenerate_sets": sum(bool(r.get("entropy_degenerate")) for recs in records.values() for r in recs),
            "entropy_dims": dims, "measured_states": measured_states, "runs_taken_from": taken_from(records)}


def taken_from(records: dict[str, list[dict]]) -> dict[str, str]:
    """"METHOD_seedS" -> the comparison folder each run taken over from another comparison came from."""
    return {f"{m}_seed{r['seed']}": r["copied_from"] for m, recs in records.items() for r in recs if r.get("copied_from")}


def paper_ordering(entropies: dict[str, list[float]], best: str = "chronogem", worst: str = "random") -> dict[str, Any]:
    """Whether one env's per-seed entropies ``{method: [nats per seed]}`` follow the paper's ordering
    (``best`` highest, ``worst`` lowest), by the means and by the seeds: ``*_separated`` also asks that
    every seed of ``best`` lie above every seed of the others (of ``worst``: below), which with a handful of
    seeds is the honest version of "clearly". ``gap_nats``: best's mean minus the runner-up's."""
    missing = [m for m in (best, worst) if not entropies.get(m)]
    if missing:
        raise ValueError(f"no entropies for {missing}; have {sorted(entropies)}")
    means = {m: float(np.mean(v)) for m, v in entropies.items() if v}
    order = sorted(means, key=lambda m: -means[m])
    others = [m for m in means if m != best]
    rest = [m for m in means if m != worst]
    return {"ordering": order,
            "best_highest": order[0] == best,
            "best_separated": bool(others) and min(entropies[best]) > max(max(entropies[m]) for m in others),
            "worst_lowest": order[-1] == worst,
            "worst_separated": bool(rest) and max(entropies[worst]) < min(min(entropies[m]) for m in rest),
            "gap_nats": means[best] - max((means[m] for m in others), default=math.nan)}


def run_devices(records: dict[str, list[dict]]) -> dict[str, int]:
    """How many runs each device ran (the ``run_device`` of their timing files; "unrecorded" where a
    run's timing is gone). A comparison resumed on another machine mixes devices: its wall times then
    compare only between runs of one device."""
    counts: dict[str, int] = {}
    for recs in records.values():
        for r in recs:
            name = r.get("run_device") or "unrecorded"
            counts[name] = counts.get(name, 0) + 1
    return counts


def devices_text(devices: dict[str, int]) -> str:
    """``run_devices`` in words: the device alone when every run had it, else each with its run count."""
    if len(devices) == 1:
        return next(iter(devices))
    return "; ".join(f"{name}: {n} run{'s' if n != 1 else ''}" for name, n in sorted(devices.items(), key=lambda kv: -kv[1]))


def _table_lines(config: Any, summary: dict[str, Any]) -> list[str]:
    """The markdown table of ``summary``'s methods: both entropy estimates, coverage, spread, run times."""
    header = ["method", "entropy upper bound (nats)", "k-NN entropy (nats)", "distinct states", "occupied grid cells",
              "KL to uniform (occupied)"]
    extra, rooms = [], []
    spec = envs.spec(config.env)
    if spec.rooms:
        header += ["free cells visited", "KL to uniform (free)"]
        extra = ["free_visited_fraction", "free_kl_to_uniform"]
        rooms = list(next(iter(summary["methods"].values()))["room_shares"])
        header += [f"share in {r}" for r in rooms]
    if spec.planar:
        header += ["occupied x bins"]
        extra = ["x_occupied"]
    header += ["root spread (RMS)", "wall time per run (s)"]
    keys = ["entropy", "entropy_knn", "num_distinct", "grid_occupied", "grid_kl_to_uniform_occupied"] + extra
    rows = [[method] + [pm(*row[k]) for k in keys] + [pm(*row["room_shares"][r]) for r in rooms]
            + [pm(*row["root_spread"]), pm(*row["run_wall_s"])] for method, row in summary["methods"].items()]
    return markdown_table(header, rows).splitlines()


def _report_text(config: Any, summary: dict[str, Any]) -> str:
    extent, cell = envs.spec(config.env).grid
    mixed = len(summary.get("run_devices", {})) > 1
    coords = ", ".join(summary.get("coordinates") or ["observations"])
    knn = summary.get("ordering_by_knn_entropy")
    return (f"# Exploration comparison on {config.env}\n\nDevice: **{summary['device']}**"
            + (" (the wall times compare only between runs of one device; each run's is in metrics/)" if mixed else "")
            + f". {config.seeds} seed(s) per method, "
            f"{summary['interactions_per_method']} environment steps each; mean ± standard deviation over seeds. "
            f"Every set is measured on {summary['measured_states']} of its distinct states (copies left by "
            f"resampling removed, then a fixed random subset of a larger set), so that all methods are compared at one "
            f"size. Coordinates of the entropy estimates: {coords}. " + _dims_text(summary["entropy_dims"]) +
            f"Entropy upper bound: held-out cross-entropy of a {config.entropy.density} {dict(config.entropy.hparams)} "
            f"fitted on {config.entropy.train_fraction:.0%} of each set (same model for every method); "
            f"{summary.get('degenerate_sets', 0)} set(s) flagged as lying on a lower-dimensional manifold, where the "
            f"bound is not a measure of spread. k-NN entropy: Kozachenko-Leonenko, k = {getattr(config, 'knn_k', 3)}. "
            f"Grid: cells of {cell} over {extent}.\n\n" + "\n".join(_table_lines(config, summary)) + "\n\n"
            f"Ordering by the entropy bound: {' > '.join(summary['ordering_by_entropy'])}.\n"
            + (f"Ordering by the k-NN entropy: {' > '.join(knn)} (the two estimators "
               f"{'agree' if summary.get('estimators_agree_on_ordering') else 'disagree'}).\n" if knn else "")
            + (f"\nThe paper's ordering, by the bound: {ordering_text(summary['paper_ordering'])}\n"
               if summary.get("paper_ordering") else "")
            + (f"The paper's ordering, by the k-NN entropy: {ordering_text(summary['paper_ordering_knn'])}\n"
               if summary.get("paper_ordering_knn") else "")
            + _taken_text(summary.get("runs_taken_from") or {}))


def _taken_text(taken: dict[str, str]) -> str:
    """The runs taken over from other comparisons, in words (none: nothing)."""
    if not taken:
        return ""
    by_source: dict[str, list[str]] = {}
    for run, source in sorted(taken.items()):
        by_source.setdefault(source, []).append(run)
    return "".join(f"\nRuns taken over from the comparison in {source} (made with the same settings for them): "
                   f"{', '.join(runs)}.\n" for source, runs in by_source.items())


def write_report(out: str, config: Any, env: Any, records: dict[str, list[dict]], summary: dict[str, Any],
                 roots: list[tuple[str, int, np.ndarray]]) -> None:
    """table.md, summary.json, entropy_box.png, and from ``roots`` (method, seed, (n, 2) root positions of
    the measured states: ``chronogem.compare.heatmap_roots``) heatmaps.png and, for the planar bodies,
    x_hist.png. ``config``: the run's ``CompareConfig``."""
    write_json(os.path.join(out, "summary.json"), summary, default=float)
    extent, cell = envs.spec(config.env).grid
    text = _report_text(config, summary)
    write_text(os.path.join(out, "table.md"), text)
    plots.entropy_boxplot(os.path.join(out, "entropy_box.png"),
                          {m: [r["entropy"] for r in recs] for m, recs in records.items()},
                          f"{config.env}: entropy upper bound per seed (nats)")
    # the states the metrics saw, so that the pictures compare sets of one size
    found = roots
    if not found:
        return
    panels = [(m if s == 0 else f"{m} (seed {s})", xy) for m, s, xy in found]
    if envs.spec(config.env).rooms:  # the whole maze, walls drawn
        plots.heatmap_grid(os.path.join(out, "heatmaps.png"), panels, extent, cell, walls=np.asarray(env.walls))
    else:  # the bodies: zoomed to where the roots are (at small N and T they cover a few cells of the grid)
        plots.heatmap_grid(os.path.join(out, "heatmaps.png"), panels, *view_extent([xy for _, xy in panels], extent))
    if envs.spec(config.env).planar:
        plots.x_histograms(os.path.join(out, "x_hist.png"), {m: xy[:, 0] for m, xy in panels},
                           title=f"{config.env}: root x of the goal sets (seed 0 unless named)")


def ordering_text(verdict: dict[str, Any]) -> str:
    """``paper_ordering``'s verdict in words."""
    def part(name: str, place: str, on_mean: bool, separated: bool) -> str:
        if not on_mean:
            return f"{name} is not {place}"
        return f"{name} {place}" + (" on every seed" if separated else " on the mean only (seeds overlap)")

    return (part("ChronoGEM", "highest", verdict["best_highest"], verdict["best_separated"]) + "; "
            + part("the random walk", "lowest", verdict["worst_lowest"], verdict["worst_separated"])
            + f" (ChronoGEM's mean minus the best other: {verdict['gap_nats']:+.3g} nats).")


def view_extent(xys: list[np.ndarray], extent: tuple[float, float, float, float], cells_across: int = 80,
                margin: float = 0.1) -> tuple[tuple[float, float, float, float], float]:
    """The square a heatmap of the point sets ``xys`` [(n, 2), ...] shows, and its cell: the smallest square
    around every point, widened by ``margin`` of its side on each edge, cut into ``cells_across`` cells a
    side, and kept inside ``extent`` (the fixed grid the metrics count on). The pictures then show the sets'
    shape whatever their reach; the occupied-cell counts stay on the fixed grid."""
    pts = np.concatenate([np.asarray(xy, np.float64).reshape(-1, 2) for xy in xys])
    pts = pts[np.isfinite(pts).all(1)]
    if pts.size == 0:
        raise ValueError("view_extent: no finite points")
    x0, x1, y0, y1 = extent
    lo, hi = pts.min(0), pts.max(0)
    full = min(x1 - x0, y1 - y0)
    side = min(max(float((hi - lo).max()) * (1 + 2 * margin), 1e-3 * full), full)
    centre = (lo + hi) / 2
    # shift the square back inside the fixed extent where it pokes out
    cx = float(np.clip(centre[0], x0 + side / 2, x1 - side / 2))
    cy = float(np.clip(centre[1], y0 + side / 2, y1 - side / 2))
    return (cx - side / 2, cx + side / 2, cy - side / 2, cy + side / 2), side / cells_across


def _dims_text(dims: list[int]) -> str:
    if len(dims) == 1:
        return f"The entropy is over the {dims[0]} coordinates that vary (constant ones left out). "
    if not dims:
        return ""
    return (f"**Warning: the sets' entropies are over different numbers of varying coordinates ({dims}); "
            "those bounds do not compare.** ")
