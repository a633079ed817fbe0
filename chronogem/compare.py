"""The paper's exploration comparison: ChronoGEM against the random walk, RND and SMM on one env.

Every method gets the same number of environment steps (ChronoGEM's K*N*T unless the user sets a
budget) and writes a goal set in chronogem.dataset's format under ``OUT/goals/METHOD_seedS.npz``; each
goal set is then measured with the same metrics (the held-out cross-entropy upper bound of the entropy,
with one model size for every method, and the root's coverage of a fixed grid), on the same number of
states for every method (ChronoGEM's N unless set; a fixed random subset of a larger set), into
``OUT/metrics/METHOD_seedS.json``, with the measured states' root positions beside it
(``METHOD_seedS.roots.npy``, (n, 2)). Both steps are resumable: a goal set or a metrics file that is
already there is not recomputed, and a run whose metrics are there is not rerun even when its goal set is
gone (goal sets are large: a GPU run may keep only the metrics). The report is ``OUT/table.md`` and
``OUT/summary.json`` (mean and spread over seeds), ``OUT/entropy_box.png`` and ``OUT/heatmaps.png`` (the
lowest seed of each method whose roots are at hand, on one colour scale; the maze with its walls, the
bodies from above, zoomed to where their roots are), plus ``OUT/x_hist.png`` for the planar bodies.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Any, Callable

import numpy as np

from chronogem import validate
from chronogem.agents import AUTO, UPDATE_MODES
from chronogem.envs import NAMES as ENV_NAMES
from chronogem.files import write_json, write_text
from chronogem.metrics import EntropyConfig

METHODS = ("chronogem", "random", "rnd", "smm")
PLANAR = ("hopper", "walker2d", "halfcheetah")  # bodies that move along x only

# The fixed grid of each env's coverage: (extent (x0, x1, y0, y1), cell). The maze is its square; the
# bodies a square around the origin wide enough for what ChronoGEM reached on the GPU (points outside are
# counted as outside, never dropped silently).
GRIDS: dict[str, tuple[tuple[float, float, float, float], float]] = {
    "maze": ((-100.0, 100.0, -100.0, 100.0), 2.0),
    "hopper": ((-20.0, 20.0, -20.0, 20.0), 0.25),
    "walker2d": ((-20.0, 20.0, -20.0, 20.0), 0.25),
    "halfcheetah": ((-40.0, 40.0, -40.0, 40.0), 0.5),
    "ant": ((-40.0, 40.0, -40.0, 40.0), 0.5),
    "humanoid": ((-20.0, 20.0, -20.0, 20.0), 0.25),
}


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """What ``chronogem compare`` runs and how it measures."""

    env: str = "maze"
    """Environment name (chronogem.envs.NAMES)."""

    methods: tuple[str, ...] = METHODS
    """Methods to compare, among ``chronogem.compare.METHODS``: at least one, none twice."""

    seeds: int = 3
    """Seeds per method (0 .. seeds - 1; >= 1)."""

    interactions: int | None = None
    """Environment steps given to every baseline (>= 1); None: ChronoGEM's own K*N*T, so that all spend the
    same."""

    entropy: EntropyConfig = EntropyConfig()
    """The entropy estimate's density model and fit, the same for every method."""

    measure_states: int | None = None
    """States of each goal set that the metrics see, so that every method is measured at the same size
    (the random walk spends the budget on budget // T walkers, 4x ChronoGEM's N at K = 4, and a density
    fitted on more states gives a tighter, lower entropy bound and more occupied cells): larger sets are
    measured on a random subset of this size (>= 1). None: ChronoGEM's N."""

    entropy_max_states: int = 2**14
    """At most this many states are measured (>= 1), whatever ``measure_states`` says (the estimate's cost
    grows with the states; its noise is reported)."""

    measure_device: str | None = None
    """Device of the entropy estimate's fit: None picks the GPU when torch sees one, else the CPU. Fitted
    on the host CPU of a GPU machine (16 cores), four comparisons run in parallel were all still fitting
    their first set's estimate after 400 s (H200 host), while one comparison alone on an H100 host had
    measured four sets within a 280 s job."""

    learner_update_mode: str | None = None
    """How RND's and SMM's SAC updates run (``chronogem.agents.UPDATE_MODES`` or "auto"); None keeps the
    baselines' own setting ("auto": cuda-graph on a GPU). A way out should the CUDA graph misbehave."""

    def __post_init__(self) -> None:
        validate.one_of(self, "env", ENV_NAMES)
        validate.require(self, "methods", lambda v: len(v) > 0 and all(m in METHODS for m in v),
                         f"a non-empty tuple of methods among {', '.join(METHODS)}")
        validate.require(self, "methods", lambda v: len(set(v)) == len(v), "a tuple naming each method once")
        validate.integer_at_least(self, 1, "seeds", "entropy_max_states")
        for name in ("interactions", "measure_states"):
            if getattr(self, name) is not None:
                validate.integer_at_least(self, 1, name)
        validate.instance(self, "entropy", EntropyConfig)
        validate.require(self, "measure_device", lambda v: v is None or isinstance(v, str), "a device name or None")
        if self.learner_update_mode is not None:
            validate.one_of(self, "learner_update_mode", (AUTO,) + UPDATE_MODES)


def dataset_path(out: str, method: str, seed: int) -> str:
    return os.path.join(out, "goals", f"{method}_seed{seed}.npz")


def metrics_path(out: str, method: str, seed: int) -> str:
    return os.path.join(out, "metrics", f"{method}_seed{seed}.json")


def roots_path(out: str, method: str, seed: int) -> str:
    """(n, 2) float64 root positions of the states the metrics of that run measured (the heatmaps' data)."""
    return os.path.join(out, "metrics", f"{method}_seed{seed}.roots.npy")


def timing_path(out: str, method: str, seed: int) -> str:
    return os.path.join(out, "goals", f"{method}_seed{seed}.timing.json")


# -- running the methods -------------------------------------------------------------------------------------
Runner = Callable[..., None]  # (path, env_name, env, seed, interactions, explorer_config, progress) -> None


def _run_chronogem(path: str, env_name: str, env: Any, seed: int, interactions: int, explorer_config: Any,
                   progress: bool, env_overrides: dict) -> None:
    from chronogem.explorer import Explorer, save_result, torso_above
    from chronogem.cli import ENV_PRIORS

    cfg = dataclasses.replace(explorer_config, seed=seed)
    prior = torso_above(ENV_PRIORS[env_name]) if env_name in ENV_PRIORS else None
    result = Explorer(env, cfg, prior=prior).run(progress=progress)
    save_result(path, env_name, result, cfg, env_overrides=env_overrides, with_ancestry=True)


def _run_random(path: str, env_name: str, env: Any, seed: int, interactions: int, explorer_config: Any,
                progress: bool, env_overrides: dict) -> None:
    from chronogem.baselines import RandomWalkConfig, random_walk_goals, save_random_walk

    # Episodes as long as ChronoGEM's horizon: the same reachable set, reached by a uniform policy.
    cfg = RandomWalkConfig(horizon=explorer_config.horizon, seed=seed)
    state, _ = random_walk_goals(env, cfg, interactions=interactions)
    save_random_walk(path, env_name, state, cfg, env_overrides=env_overrides)


def learned_config(kind: str, explorer_config: Any, seed: int, update_mode: str | None = None) -> Any:
    """RND's or SMM's config for one seed of the comparison: ChronoGEM's horizon as the episode length,
    ChronoGEM's N as the number of final states, and ``update_mode`` (if given) for its SAC updates."""
    from chronogem import baselines

    config_cls = {"rnd": baselines.RNDConfig, "smm": baselines.SMMConfig}[kind]
    fields = {f.name for f in dataclasses.fields(config_cls)}
    values: dict[str, Any] = {"seed": seed}
    for name, value in (("episode_length", explorer_config.horizon), ("num_states", explorer_config.num_states)):
        if name in fields:
            values[name] = value
    cfg = config_cls(**values)
    if update_mode is not None:
        cfg = dataclasses.replace(cfg, sac=dataclasses.replace(cfg.sac, update_mode=update_mode))
    return cfg


def _run_learned(kind: str) -> Runner:
    """RND or SMM: a SAC policy trained on an intrinsic reward for the budget (``learned_config``)."""

    def run(path: str, env_name: str, env: Any, seed: int, interactions: int, explorer_config: Any,
            progress: bool, env_overrides: dict, update_mode: str | None = None) -> None:
        from chronogem import baselines

        goals_fn, save_fn = {"rnd": (baselines.rnd_goals, baselines.save_rnd),
                             "smm": (baselines.smm_goals, baselines.save_smm)}[kind]
        cfg = learned_config(kind, explorer_config, seed, update_mode)
        state, info = goals_fn(env, cfg, interactions=interactions, progress=progress)
        save_fn(path, env_name, state, cfg, info)

    return run


RUNNERS: dict[str, Runner] = {"chronogem": _run_chronogem, "random": _run_random,
                              "rnd": _run_learned("rnd"), "smm": _run_learned("smm")}


def check_methods(methods: tuple[str, ...]) -> None:
    unknown = [m for m in methods if m not in RUNNERS]
    if unknown or not methods:
        raise ValueError(f"unknown method(s) {unknown or '(none given)'}; valid: {', '.join(METHODS)}")


# -- measuring ---------------------------------------------------------------------------------------------
def measure_subset(n: int, limit: int, seed: int = 0) -> np.ndarray:
    """Indices of the states a goal set of ``n`` is measured on: all of them if ``n <= limit``, else
    ``limit`` drawn without replacement (fixed seed, so a re-measurement gives the same subset)."""
    if limit < 1:
        raise ValueError(f"states to measure must be >= 1, got {limit}")
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=limit, replace=False))


def measure(goals: Any, env: Any, env_name: str, config: CompareConfig,
            num_states: int | None = None) -> dict[str, Any]:
    """The metrics of one goal set (chronogem.dataset.GoalSet) on at most ``num_states`` of its states
    (``measure_subset``; None: ``config.entropy_max_states``): entropy upper bound of the observations,
    grid coverage of the root, and for the maze the share of each room and of the free cells visited."""
    import jax.numpy as jnp

    from chronogem import metrics

    limit = min(config.entropy_max_states, num_states or config.entropy_max_states)
    pick = measure_subset(int(goals.obs.shape[0]), limit)
    obs = goals.obs.float()[pick]
    record: dict[str, Any] = {"num_states": int(goals.obs.shape[0]), "measured_states": len(pick),
                              "interactions": goals.meta.get("interactions")}
    ent = metrics.entropy_upper_bound(obs, config.entropy, device=measure_device(config))
    record.update(entropy=ent["cross_entropy"], entropy_se=ent["standard_error"], entropy_dims=ent["dims"],
                  entropy_constant_axes=ent["constant_axes"])
    xy = _root_xy(goals, env)[pick]
    extent, cell = GRIDS[env_name]
    cov = metrics.coverage(xy, extent, cell)
    record.update({f"grid_{k}": v for k, v in cov.items()})
    if env_name == "maze":
        free = env.free_cell_mask(cell)
        record.update({f"free_{k}": v for k, v in metrics.free_space_coverage(xy, free, extent, cell).items()})
        rooms = np.asarray(env.room_index(jnp.asarray(xy, jnp.float32)))
        record["room_shares"] = {name: float(np.mean(rooms == i)) for i, (name, _) in enumerate(env.config.rooms)}
    if env_name in PLANAR:
        h = metrics.x_histogram(xy[:, 0], bins=int((extent[1] - extent[0]) / cell), range=(extent[0], extent[1]))
        record.update({f"x_{k}": v for k, v in h.items() if k not in ("counts", "edges")})
    record["root_xy"] = xy  # (n, 2): run_compare stores it beside the metrics, not in their JSON
    record["root_xy_std"] = xy.std(0).tolist()
    # RMS distance of the roots to their mean: how far the set reaches, which occupied cells undercount
    # when states clump (ChronoGEM's share ancestors at small N)
    record["root_spread"] = float(np.sqrt(xy.var(0).sum()))
    return record


def save_roots(path: str, xy: np.ndarray) -> None:
    """Write (n, 2) root positions atomically (``roots_path``)."""
    from chronogem.files import atomic_write

    xy = np.asarray(xy, np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"root positions must be (n, 2), got shape {xy.shape}")
    atomic_write(path, lambda tmp: np.save(tmp, xy), suffix=".npy")


def heatmap_roots(out: str, config: CompareConfig, env: Any, measured_states: int) -> list[tuple[str, int, np.ndarray]]:
    """(method, seed, (n, 2) roots) for each method's heatmap panel: its lowest seed whose measured roots
    were stored (``roots_path``), else whose goal set is still there (the same subset the metrics saw); a
    method with neither is left out of the pictures (its metrics still count in the table)."""
    from chronogem.dataset import load_goals

    panels = []
    for method in config.methods:
        for seed in range(config.seeds):
            if os.path.exists(roots_path(out, method, seed)):
                panels.append((method, seed, np.load(roots_path(out, method, seed))))
                break
            if os.path.exists(dataset_path(out, method, seed)):
                goals = load_goals(dataset_path(out, method, seed), env=config.env)
                panels.append((method, seed, _root_xy(goals, env)[measure_subset(len(goals), measured_states)]))
                break
    return panels


def measure_device(config: CompareConfig) -> str:
    """Where the entropy estimate is fitted (``CompareConfig.measure_device``)."""
    import torch

    if config.measure_device is not None:
        return config.measure_device
    return "cuda" if torch.cuda.is_available() else "cpu"


def check_measure_device(config: CompareConfig) -> None:
    """A measurement device torch cannot use is an error before any run, not after the first one."""
    import torch

    try:
        torch.empty(1, device=measure_device(config))
    except (RuntimeError, AssertionError) as err:
        raise ValueError(f"measure_device {config.measure_device!r} is not usable here: {err}") from err


def _root_xy(goals: Any, env: Any) -> np.ndarray:
    """(n, 2) root ground positions of a goal set, from its stored physics."""
    import jax.numpy as jnp

    from chronogem.envs import State

    physics = {k: jnp.asarray(np.asarray(v)) for k, v in goals.physics.items()}
    return np.asarray(env.root_xy(State(physics=physics, obs=jnp.asarray(goals.obs.numpy()))), np.float64)


# -- the whole comparison --------------------------------------------------------------------------------------
def run_compare(config: CompareConfig, out: str, explorer_config: Any, env_overrides: dict | None = None,
                progress: bool = True, log: Callable[[str], None] = print,
                checked: Callable[[], None] | None = None) -> dict[str, Any]:
    """Run (or load) every method and seed, measure each goal set, write the report; returns the summary.
    ``checked`` is called once the inputs have passed their checks, before the first run (the command
    line's ``chronogem.errors.inputs_checked``)."""
    from tqdm import tqdm

    from chronogem import envs
    from chronogem.dataset import load_goals

    check_methods(config.methods)
    if config.learner_update_mode is not None:
        learned_config("rnd", explorer_config, 0, config.learner_update_mode)  # a bad mode fails before any run
    check_measure_device(config)
    env_overrides = dict(env_overrides or {})
    env = envs.make(config.env, **env_overrides)
    if checked is not None:
        checked()
    budget = config.interactions or explorer_config.num_states * explorer_config.branching * explorer_config.horizon
    # every method at one size
    measured = min(config.measure_states or explorer_config.num_states, config.entropy_max_states)
    # Seed-major: every method's seed 0 before any seed 1, so that a run cut short still compares them all.
    jobs = [(m, s) for s in range(config.seeds) for m in config.methods]
    records: dict[str, list[dict]] = {m: [] for m in config.methods}
    for method, seed in tqdm(jobs, desc=f"compare {config.env}", disable=not progress):
        data = dataset_path(out, method, seed)
        mpath = metrics_path(out, method, seed)
        if not os.path.exists(data) and not os.path.exists(mpath):
            log(f"{method} seed {seed}: running ({budget} interactions)")
            os.makedirs(os.path.dirname(data), exist_ok=True)
            extra = {"update_mode": config.learner_update_mode} if method in ("rnd", "smm") else {}
            t0 = time.perf_counter()
            RUNNERS[method](data, config.env, env, seed, budget, explorer_config, progress, env_overrides, **extra)
            run_s = time.perf_counter() - t0
            log(f"{method} seed {seed}: {run_s:.1f} s")
            # beside the goal set, so that a later re-measurement still knows what the run cost, and where
            write_json(timing_path(out, method, seed), {"run_wall_s": run_s, "device": device_name()})
        if os.path.exists(mpath):
            with open(mpath) as f:
                record = json.load(f)
        else:
            t0 = time.perf_counter()
            goals = load_goals(data, env=config.env)
            record = {"method": method, "seed": seed, **measure(goals, env, config.env, config, measured)}
            xy = record.pop("root_xy", None)
            if xy is not None:  # a measure that gives no roots leaves the pictures to the goal set
                save_roots(roots_path(out, method, seed), xy)
            # wall seconds of the run (None when it was not timed) and of the metrics
            timing = {}
            if os.path.exists(timing_path(out, method, seed)):
                with open(timing_path(out, method, seed)) as f:
                    timing = json.load(f)
            record.update(run_wall_s=timing.get("run_wall_s"), run_device=timing.get("device"),
                          measure_wall_s=time.perf_counter() - t0)
            write_json(mpath, record, default=float)
        records[method].append(record)
    summary = summarize(config, records, budget, measured)
    write_report(out, config, env, records, summary)
    return summary


def _mean_std(values: list[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))], np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def summarize(config: CompareConfig, records: dict[str, list[dict]], budget: int,
              measured_states: int) -> dict[str, Any]:
    """Mean and spread (sample standard deviation over seeds) of each metric per method, and the ordering
    of the methods by mean entropy; ``measured_states``: how many states of each set were measured."""
    keys = ["entropy", "grid_occupied", "grid_kl_to_uniform_occupied", "root_spread", "run_wall_s"]
    if config.env == "maze":
        keys += ["free_visited_fraction", "free_kl_to_uniform"]
    if config.env in PLANAR:
        keys += ["x_occupied"]
    methods = {}
    for method, recs in records.items():
        row = {k: _mean_std([r.get(k) for r in recs]) for k in keys}
        if config.env == "maze":
            rooms = sorted({name for r in recs for name in r["room_shares"]})
            row["room_shares"] = {name: _mean_std([r["room_shares"][name] for r in recs]) for name in rooms}
        methods[method] = row
    order = sorted(methods, key=lambda m: -methods[m]["entropy"][0])
    # Bounds over different coordinates (a set constant where another varies) do not compare: say so.
    dims = sorted({r.get("entropy_dims") for recs in records.values() for r in recs} - {None})
    entropies = {m: [r["entropy"] for r in recs] for m, recs in records.items()}
    verdict = paper_ordering(entropies) if {"chronogem", "random"} <= set(entropies) else None
    devices = run_devices(records)
    return {"env": config.env, "device": devices_text(devices), "run_devices": devices,
            "report_device": device_name(), "seeds": config.seeds, "interactions_per_method": budget,
            "entropy_model": dataclasses.asdict(config.entropy), "methods": methods,
            "ordering_by_entropy": order, "paper_ordering": verdict, "entropy_dims": dims,
            "measured_states": measured_states}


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


def device_name() -> str:
    """The accelerator JAX simulates on, or the CPU, in words (results are recorded with it)."""
    import platform

    import jax

    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    return f"{dev.device_kind} ({dev.platform})"


def write_report(out: str, config: CompareConfig, env: Any, records: dict[str, list[dict]],
                 summary: dict[str, Any]) -> None:
    from chronogem import plots

    write_json(os.path.join(out, "summary.json"), summary, default=float)
    header = ["method", "entropy upper bound (nats)", "occupied grid cells", "KL to uniform (occupied)"]
    extra = []
    if config.env == "maze":
        header += ["free cells visited", "KL to uniform (free)"]
        extra = ["free_visited_fraction", "free_kl_to_uniform"]
        rooms = list(next(iter(summary["methods"].values()))["room_shares"])
        header += [f"share in {r}" for r in rooms]
    if config.env in PLANAR:
        header += ["occupied x bins"]
        extra = ["x_occupied"]
    header += ["root spread (RMS)", "wall time per run (s)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method, row in summary["methods"].items():
        cells = [method] + [_pm(*row[k]) for k in ["entropy", "grid_occupied", "grid_kl_to_uniform_occupied"] + extra]
        if config.env == "maze":
            cells += [_pm(*row["room_shares"][r]) for r in rooms]
        cells += [_pm(*row["root_spread"]), _pm(*row["run_wall_s"])]
        lines.append("| " + " | ".join(cells) + " |")
    extent, cell = GRIDS[config.env]
    mixed = len(summary.get("run_devices", {})) > 1
    text = (f"# Exploration comparison on {config.env}\n\nDevice: **{summary['device']}**"
            + (" (the wall times compare only between runs of one device; each run's is in metrics/)" if mixed else "")
            + f". {config.seeds} seed(s) per method, "
            f"{summary['interactions_per_method']} environment steps each; mean ± standard deviation over seeds. "
            f"Every set is measured on {summary['measured_states']} of its states (a fixed random subset of a larger "
            f"set), so that all methods are compared at one size. " + _dims_text(summary["entropy_dims"]) +
            f"Entropy: held-out cross-entropy of a {config.entropy.density} {dict(config.entropy.hparams)} fitted on "
            f"{config.entropy.train_fraction:.0%} of each goal set (an upper bound of the entropy, same model for every "
            f"method). Grid: cells of {cell} over {extent}.\n\n" + "\n".join(lines) + "\n\n"
            f"Ordering by entropy: {' > '.join(summary['ordering_by_entropy'])}.\n"
            + (f"\nThe paper's ordering: {ordering_text(summary['paper_ordering'])}\n" if summary.get("paper_ordering") else ""))
    write_text(os.path.join(out, "table.md"), text)
    plots.entropy_boxplot(os.path.join(out, "entropy_box.png"),
                          {m: [r["entropy"] for r in recs] for m, recs in records.items()},
                          f"{config.env}: entropy upper bound per seed (nats)")
    # the states the metrics saw, so that the pictures compare sets of one size
    found = heatmap_roots(out, config, env, summary["measured_states"])
    if not found:
        return
    panels = [(m if s == 0 else f"{m} (seed {s})", xy) for m, s, xy in found]
    if config.env == "maze":  # the whole maze, walls drawn
        plots.heatmap_grid(os.path.join(out, "heatmaps.png"), panels, extent, cell, walls=np.asarray(env.walls))
    else:  # the bodies: zoomed to where the roots are (at small N and T they cover a few cells of GRIDS)
        plots.heatmap_grid(os.path.join(out, "heatmaps.png"), panels, *view_extent([xy for _, xy in panels], extent))
    if config.env in PLANAR:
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


def _pm(mean: float, std: float) -> str:
    return "n/a" if math.isnan(mean) else f"{mean:.3g} ± {std:.2g}"
