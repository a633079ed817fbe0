"""The paper's exploration comparison: ChronoGEM against the random walk, RND and SMM on one env.

Every method gets the same number of environment steps (ChronoGEM's K*N*T unless the user sets a
budget) and writes a goal set in chronogem.dataset's format under ``OUT/goals/METHOD_seedS.npz``; each
goal set is then measured with the same metrics (the held-out cross-entropy upper bound of the entropy,
with one model size for every method, and the root's coverage of a fixed grid), on the same number of
states for every method (ChronoGEM's N unless set; a fixed random subset of a larger set), into
``OUT/metrics/METHOD_seedS.json``, with the measured states' root positions beside it
(``METHOD_seedS.roots.npy``, (n, 2)). Both steps are resumable: a goal set or a metrics file that is
already there is not recomputed, and a run whose metrics are there is not rerun even when its goal set is
gone (goal sets are large: a GPU run may keep only the metrics); such a run is measured again at a smaller
size from the measured coordinates and roots stored beside its metrics. The baselines' runs of another
comparison that differs in ChronoGEM's settings alone can be taken over (``baselines_from``,
chronogem.compare_runs). The report is ``OUT/table.md`` and
``OUT/summary.json`` (mean and spread over seeds), ``OUT/entropy_box.png`` and ``OUT/heatmaps.png`` (the
lowest seed of each method whose roots are at hand, on one colour scale; the maze with its walls, the
bodies from above, zoomed to where their roots are), plus ``OUT/x_hist.png`` for the planar bodies.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any, Callable, Literal

import numpy as np
import torch
from tqdm import tqdm

from chronogem import baselines, bridge, envs, metrics, validate
from chronogem.agents import AUTO, UPDATE_MODES
from chronogem.baselines import RandomWalkConfig, random_walk_goals, save_random_walk
from chronogem.compare_report import device_name, summarize, write_report
from chronogem.dataset import distinct_rows, load_goals
from chronogem.envs import NAMES as ENV_NAMES
from chronogem.envs import State
from chronogem.explorer import Explorer, env_prior, save_result
# The folder's files and settings, re-exported here for the callers of chronogem.compare.
from chronogem.compare_runs import (SETTINGS, check_baseline_source, claim_folder,  # noqa: F401
                                    coords_path, dataset_path, import_baselines, metrics_path, roots_path,
                                    run_settings, settings_changes, timing_path)
from chronogem.files import atomic_write, check_output_folder, write_json
from chronogem.metrics import EntropyConfig

METHODS = ("chronogem", "random", "rnd", "smm")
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
    """Device of the entropy estimate's fit (e.g. cpu, cuda:0): None picks the GPU when torch sees one, else
    the CPU (a GPU machine's host CPU fits far slower: benchmarks/results/compare_bodies_gpu_h200_stalled_fits/)."""

    learner_update_mode: str | None = None
    """How RND's and SMM's SAC updates run (``chronogem.agents.UPDATE_MODES`` or "auto"); None keeps the
    baselines' own setting ("auto": cuda-graph on a GPU). A way out should the CUDA graph misbehave."""

    coordinates: Literal["intrinsic", "observations"] = "intrinsic"
    """What the entropy estimates see: "intrinsic", the env's coordinates with a density (``Env.coordinates``:
    the maze's point; the bodies' generalised positions, orientations as rotation vectors, the root's
    position kept so that travel counts), or "observations" (the bodies' body positions: a smooth function of
    fewer joint coordinates, so the set lies on a manifold, has no differential entropy, and its bound
    measures how sharply the model fits a thin set; kept for comparison with earlier tables)."""

    knn_k: int = 3
    """k of the second, model-free estimate (``chronogem.metrics.knn_entropy``, >= 1)."""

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
        validate.one_of(self, "coordinates", ("intrinsic", "observations"))
        validate.integer_at_least(self, 1, "knn_k")


# -- running the methods -------------------------------------------------------------------------------------
Runner = Callable[..., None]  # (path, env_name, env, seed, interactions, explorer_config, progress) -> None


def _run_chronogem(path: str, env_name: str, env: Any, seed: int, interactions: int, explorer_config: Any,
                   progress: bool, env_overrides: dict) -> None:
    cfg = dataclasses.replace(explorer_config, seed=seed)
    result = Explorer(env, cfg, prior=env_prior(env_name)).run(progress=progress)
    save_result(path, env_name, result, cfg, env_overrides=env_overrides, with_ancestry=True)


def _run_random(path: str, env_name: str, env: Any, seed: int, interactions: int, explorer_config: Any,
                progress: bool, env_overrides: dict) -> None:

    # Episodes as long as ChronoGEM's horizon: the same reachable set, reached by a uniform policy.
    cfg = RandomWalkConfig(horizon=explorer_config.horizon, seed=seed)
    state, _ = random_walk_goals(env, cfg, interactions=interactions)
    save_random_walk(path, env_name, state, cfg, env_overrides=env_overrides)


def learned_config(kind: str, explorer_config: Any, seed: int, update_mode: str | None = None) -> Any:
    """RND's or SMM's config for one seed of the comparison: ChronoGEM's horizon as the episode length,
    ChronoGEM's N as the number of final states, and ``update_mode`` (if given) for its SAC updates."""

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


def goal_coordinates(goals: Any, env: Any) -> np.ndarray:
    """(n, d) float32 intrinsic coordinates (``Env.coordinates``) of every state of a goal set
    (chronogem.dataset.GoalSet), from its physics states."""
    physics = {k: bridge.from_host(v) for k, v in goals.physics.items()}
    return np.array(env.coordinates(physics), np.float32)


def measured_coordinates(goals: Any, env: Any, config: CompareConfig) -> tuple[np.ndarray, tuple[str, ...]]:
    """(n, d) float32 coordinates of every state of a goal set for the entropy estimates, and their names."""
    if config.coordinates == "observations":
        return np.array(goals.obs, np.float32), tuple(f"obs_{i}" for i in range(goals.obs.shape[1]))
    return goal_coordinates(goals, env), tuple(env.coordinate_names)


def entropies(coords: np.ndarray, config: CompareConfig) -> dict[str, Any]:
    """Both entropy estimates of one set of distinct coordinates (n, d): the held-out bound and the
    k-nearest-neighbour estimate, with the bound's degeneracy flag."""
    x = torch.as_tensor(coords)
    ent = metrics.entropy_upper_bound(x, config.entropy, device=measure_device(config))
    knn = metrics.knn_entropy(x, k=config.knn_k, device=measure_device(config))
    return {"entropy": ent["cross_entropy"], "entropy_se": ent["standard_error"], "entropy_dims": ent["dims"],
            "entropy_constant_axes": ent["constant_axes"], "entropy_degenerate": ent["degenerate"],
            "entropy_knn": knn.entropy}


def measure(goals: Any, env: Any, env_name: str, config: CompareConfig,
            num_states: int | None = None) -> dict[str, Any]:
    """The metrics of one goal set (chronogem.dataset.GoalSet) on at most ``num_states`` of its distinct
    states (copies left by resampling removed first, then ``measure_subset``; None:
    ``config.entropy_max_states``): both entropy estimates of its coordinates (``config.coordinates``), grid
    coverage of the root, and for the maze the share of each room and of the free cells visited. The
    measured coordinates come back as ``coords`` (stored beside the metrics, not in their JSON)."""
    limit = min(config.entropy_max_states, num_states or config.entropy_max_states)
    coords, names = measured_coordinates(goals, env, config)
    distinct = distinct_rows(torch.as_tensor(coords)).numpy()
    pick = distinct[measure_subset(len(distinct), limit)]
    record: dict[str, Any] = {"num_states": int(goals.obs.shape[0]), "num_distinct": int(len(distinct)),
                              "interactions": goals.meta.get("interactions"),
                              "coordinates": config.coordinates, "coordinate_names": list(names)}
    return {**record, **point_metrics(coords[pick], _root_xy(goals, env)[pick], env, env_name, config)}


def point_metrics(coords: np.ndarray, xy: np.ndarray, env: Any, env_name: str, config: CompareConfig) -> dict[str, Any]:
    """The metrics of the measured states alone, from their (n, d) distinct coordinates and (n, 2) root
    positions: both entropy estimates, grid coverage of the root, the maze's room shares and free cells,
    the planar bodies' x histogram, the roots' spread; ``coords`` and ``root_xy`` come back with them."""
    record: dict[str, Any] = {"measured_states": len(coords), **entropies(coords, config), "coords": coords}
    spec = envs.spec(env_name)
    extent, cell = spec.grid
    cov = metrics.coverage(xy, extent, cell)
    record.update({f"grid_{k}": v for k, v in cov.items()})
    if spec.rooms:
        free = env.free_cell_mask(cell)
        record.update({f"free_{k}": v for k, v in metrics.free_space_coverage(xy, free, extent, cell).items()})
        record["room_shares"] = env.room_shares(xy)
    if spec.planar:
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
    xy = np.asarray(xy, np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"root positions must be (n, 2), got shape {xy.shape}")
    atomic_write(path, lambda tmp: np.save(tmp, xy), suffix=".npy")


def save_coords(path: str, coords: np.ndarray) -> None:
    """Write (n, d) measured coordinates atomically (``coords_path``)."""
    atomic_write(path, lambda tmp: np.save(tmp, np.asarray(coords, np.float32)), suffix=".npy")


def heatmap_roots(out: str, config: CompareConfig, env: Any, measured_states: int) -> list[tuple[str, int, np.ndarray]]:
    """(method, seed, (n, 2) roots) for each method's heatmap panel: its lowest seed whose measured roots
    were stored (``roots_path``), else whose goal set is still there (the same subset the metrics saw); a
    method with neither is left out of the pictures (its metrics still count in the table)."""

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

    if config.measure_device is not None:
        return config.measure_device
    return "cuda" if torch.cuda.is_available() else "cpu"


def check_measure_device(config: CompareConfig) -> None:
    """A measurement device torch cannot use is an error before any run, not after the first one."""

    try:
        torch.empty(1, device=measure_device(config))
    except (RuntimeError, AssertionError) as err:
        raise ValueError(f"measure_device {config.measure_device!r} is not usable here: {err}") from err


def _root_xy(goals: Any, env: Any) -> np.ndarray:
    """(n, 2) root ground positions of a goal set, from its stored physics."""
    physics = {k: bridge.from_host(v) for k, v in goals.physics.items()}
    return np.asarray(env.root_xy(State(physics=physics, obs=bridge.from_host(goals.obs))), np.float64)


# -- the whole comparison --------------------------------------------------------------------------------------
def _measure_run(out: str, method: str, seed: int, env: Any, config: CompareConfig, measured: int) -> dict[str, Any]:
    """Measure one run's goal set on ``measured`` distinct states; write its metrics (with the run's timing),
    root positions and measured coordinates beside it, and return the record."""
    t0 = time.perf_counter()
    goals = load_goals(dataset_path(out, method, seed), env=config.env)
    record = {"method": method, "seed": seed, **measure(goals, env, config.env, config, measured)}
    timing = {}  # wall seconds of the run (None when it was not timed) and of the metrics
    if os.path.exists(timing_path(out, method, seed)):
        with open(timing_path(out, method, seed)) as f:
            timing = json.load(f)
    record.update(run_wall_s=timing.get("run_wall_s"), run_device=timing.get("device"))
    return _write_measurement(out, record, t0)


def _measure_stored(out: str, record: dict[str, Any], env: Any, config: CompareConfig, measured: int) -> dict[str, Any]:
    """Measure a run whose goal set is gone on ``measured`` of the states its stored coordinates and roots
    hold (a fixed random subset, ``measure_subset``: a random subset of a random subset of its distinct
    states); write and return the record, which keeps what the run's own record says of the run."""
    t0 = time.perf_counter()
    method, seed = record["method"], record["seed"]
    coords, xy = np.load(coords_path(out, method, seed)), np.load(roots_path(out, method, seed))
    pick = measure_subset(len(coords), measured)
    kept = {k: record[k] for k in ("method", "seed", "num_states", "num_distinct", "interactions", "coordinates",
                                   "coordinate_names", "run_wall_s", "run_device", "copied_from") if k in record}
    return _write_measurement(out, {**kept, **point_metrics(coords[pick], xy[pick], env, config.env, config),
                                    "measured_from": "stored coordinates"}, t0)


def _write_measurement(out: str, record: dict[str, Any], t0: float) -> dict[str, Any]:
    """Write a measured run's metrics (timed from ``t0``), with its roots and coordinates beside them."""
    method, seed = record["method"], record["seed"]
    xy, coords = record.pop("root_xy", None), record.pop("coords", None)
    if xy is not None:  # a measure that gives no roots leaves the pictures to the goal set
        save_roots(roots_path(out, method, seed), xy)
    if coords is not None:
        save_coords(coords_path(out, method, seed), coords)
    record["measure_wall_s"] = time.perf_counter() - t0
    write_json(metrics_path(out, method, seed), record, default=float)
    return record


def _remeasurable(out: str, method: str, seed: int) -> str | None:
    """How a run can be measured again: from its goal set, from its stored coordinates and roots, or not."""
    if os.path.exists(dataset_path(out, method, seed)):
        return "goals"
    if os.path.exists(coords_path(out, method, seed)) and os.path.exists(roots_path(out, method, seed)):
        return "stored"
    return None


def _at_one_size(out: str, records: dict[str, list[dict]], env: Any, config: CompareConfig,
                 log: Callable[[str], None]) -> int:
    """Sets with fewer distinct states than the size asked for (ChronoGEM's copies) set the size for all: the
    others are measured again on that many (``records`` updated in place), from their goal sets or else from
    their stored measured states. Returns that size."""
    fewest = min(r["measured_states"] for recs in records.values() for r in recs)
    for method, recs in records.items():
        for i, r in enumerate(recs):
            how = _remeasurable(out, method, r["seed"]) if r["measured_states"] > fewest else None
            if how is not None:
                log(f"{method} seed {r['seed']}: measured again on {fewest} distinct states ({how})")
                recs[i] = (_measure_run(out, method, r["seed"], env, config, fewest) if how == "goals"
                           else _measure_stored(out, r, env, config, fewest))
    return fewest


def run_compare(config: CompareConfig, out: str, explorer_config: Any, env_overrides: dict | None = None,
                progress: bool = True, log: Callable[[str], None] = print,
                checked: Callable[[], None] | None = None, overwrite: bool = False,
                baselines_from: str | None = None) -> dict[str, Any]:
    """Run (or load) every method and seed, measure each goal set, write the report; returns the summary.
    A folder that holds runs is continued only if they were made with the same settings (``claim_folder``);
    ``overwrite`` starts it again. ``baselines_from``: another comparison folder whose baseline runs are
    taken over where this one lacks them (``compare_runs.import_baselines``; its settings must agree on
    everything a baseline depends on). ``checked`` is called once the inputs have passed their checks,
    before the first run (the command line's ``chronogem.errors.inputs_checked``)."""
    check_methods(config.methods)
    if config.learner_update_mode is not None:
        learned_config("rnd", explorer_config, 0, config.learner_update_mode)  # a bad mode fails before any run
    check_measure_device(config)
    check_output_folder(out)
    env_overrides = dict(env_overrides or {})
    env = envs.make(config.env, **env_overrides)
    budget = config.interactions or explorer_config.num_states * explorer_config.branching * explorer_config.horizon
    # every method at one size
    measured = min(config.measure_states or explorer_config.num_states, config.entropy_max_states)
    settings = run_settings(config, explorer_config, env_overrides, budget, measured)
    if baselines_from is not None:
        check_baseline_source(baselines_from, settings)
    claim_folder(out, settings, overwrite)
    if baselines_from is not None:
        import_baselines(out, baselines_from, config.methods, config.seeds, log)
    if checked is not None:
        checked()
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
            record = _measure_run(out, method, seed, env, config, measured)
        records[method].append(record)
    measured = _at_one_size(out, records, env, config, log)
    summary = summarize(config, records, budget, measured)
    write_report(out, config, env, records, summary, heatmap_roots(out, config, env, summary["measured_states"]))
    return summary


