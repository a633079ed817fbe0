"""A comparison folder's files: where each run's goal set, timing, metrics and measured states lie, the
record of the settings that made them (``settings.json``), and runs taken over from another comparison.

A baseline's run depends on less than the folder's settings: the random walk, RND and SMM read of the
explorer's config only its N and its horizon, so a comparison that changes ChronoGEM alone (its weight
rule, its density) can take over another comparison's baseline runs (``import_baselines``) instead of
spending their budget again, as long as everything those runs depend on agrees.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from typing import Any, Callable

from chronogem import envs
from chronogem.files import atomic_write, remove_stale_temporaries, write_json


def dataset_path(out: str, method: str, seed: int) -> str:
    return os.path.join(out, "goals", f"{method}_seed{seed}.npz")


def metrics_path(out: str, method: str, seed: int) -> str:
    return os.path.join(out, "metrics", f"{method}_seed{seed}.json")


def coords_path(out: str, method: str, seed: int) -> str:
    """(n, d) float32 coordinates of the states that run's entropy estimates measured (re-measurable
    without the goal set)."""
    return os.path.join(out, "metrics", f"{method}_seed{seed}.coords.npy")


def roots_path(out: str, method: str, seed: int) -> str:
    """(n, 2) float64 root positions of the states the metrics of that run measured (the heatmaps' data)."""
    return os.path.join(out, "metrics", f"{method}_seed{seed}.roots.npy")


def timing_path(out: str, method: str, seed: int) -> str:
    return os.path.join(out, "goals", f"{method}_seed{seed}.timing.json")


# -- the settings a folder's runs were made with ---------------------------------------------------------------
SETTINGS = "settings.json"

BASELINE_EXPLORER_FIELDS = ("num_states", "horizon")
"""What the baselines read of the explorer's config (``compare.learned_config``, ``compare._run_random``):
their number of final states and their episode length."""


def run_settings(config: Any, explorer_config: Any, env_overrides: dict, budget: int, measured: int) -> dict[str, Any]:
    """Everything a comparison folder's goal sets and metrics depend on, as plain JSON values: the env and its
    overrides, the explorer's config, every method's budget, the baselines' update mode, and how the sets
    are measured. (The methods and seeds may grow from one call to the next: they are not in it.)"""
    return json.loads(json.dumps({
        "env": config.env, "env_overrides": envs.identity_overrides(env_overrides), "interactions": budget,
        "explorer": dataclasses.asdict(explorer_config), "learner_update_mode": config.learner_update_mode,
        "entropy": dataclasses.asdict(config.entropy), "measure_states": measured,
        "coordinates": config.coordinates, "knn_k": config.knn_k}, default=str))


def baseline_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """The part of ``run_settings`` that a baseline's run and its metrics depend on: all of it but the
    explorer's fields other than ``BASELINE_EXPLORER_FIELDS``."""
    explorer = settings.get("explorer", {})
    return {**settings, "explorer": {k: explorer.get(k) for k in BASELINE_EXPLORER_FIELDS}}


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in _flat(sub, f"{prefix}{key}.").items()}
    return {prefix[:-1]: tree}


# Explorer fields that split the work into pieces, not what it computes (rows agree to rounding): a folder
# made with other values, or before the field existed, is the same comparison.
WORK_SPLIT_FIELDS = ("explorer.score_chunk", "explorer.step_chunk")


def settings_changes(saved: dict[str, Any], settings: dict[str, Any]) -> list[str]:
    """Each setting that differs between two ``run_settings``, as "name: saved -> new" (but
    ``WORK_SPLIT_FIELDS``)."""
    old, new = _flat(saved), _flat(settings)
    return [f"{k}: {old.get(k, '(none)')!r} -> {new.get(k, '(none)')!r}" for k in sorted(set(old) | set(new))
            if old.get(k) != new.get(k) and k not in WORK_SPLIT_FIELDS]


def claim_folder(out: str, settings: dict[str, Any], overwrite: bool = False) -> None:
    """Make ``out`` the folder of a comparison with ``settings``: a new folder records them; one that
    holds runs is reused only if they were made with the same settings (field by field), else it is an
    error naming each field that differs, unless ``overwrite``, which removes the folder's runs first. The
    temporary files of writes that a kill cut short are removed."""
    path = os.path.join(out, SETTINGS)
    for folder in (out, os.path.join(out, "goals"), os.path.join(out, "metrics")):
        remove_stale_temporaries(folder)  # what a killed write left (one comparison per folder)
    held = [d for d in ("goals", "metrics") if os.path.isdir(os.path.join(out, d)) and os.listdir(os.path.join(out, d))]
    if overwrite and os.path.isdir(out):
        shutil.rmtree(out)
    elif os.path.exists(path):
        with open(path) as f:
            changes = settings_changes(json.load(f), settings)
        if changes:
            raise ValueError(f"{out} holds a comparison made with other settings ({'; '.join(changes)}); pass "
                             "--overwrite to start it again, or choose another --out")
        return
    elif held:
        raise ValueError(f"{out} holds runs ({', '.join(held)}) without a record of the settings that made them "
                         f"({SETTINGS}); pass --overwrite to start again, or choose another --out")
    write_json(path, settings)


# -- runs taken over from another comparison -------------------------------------------------------------------
def check_baseline_source(source: str, settings: dict[str, Any]) -> None:
    """``source`` is a comparison folder whose settings agree with ``settings`` on everything the baselines'
    runs depend on (``baseline_settings``); else a ValueError naming each field that differs."""
    path = os.path.join(source, SETTINGS)
    if not os.path.isfile(path):
        raise ValueError(f"--baselines-from {source}: not a comparison folder (no {SETTINGS}, the record of the "
                         "settings its runs were made with)")
    with open(path) as f:
        changes = settings_changes(baseline_settings(json.load(f)), baseline_settings(settings))
    if changes:
        raise ValueError(f"--baselines-from {source}: its baselines were made with other settings "
                         f"({'; '.join(changes)})")


def _copy(src: str, dst: str) -> None:
    os.makedirs(os.path.dirname(dst), exist_ok=True)
    atomic_write(dst, lambda tmp: shutil.copyfile(src, tmp), suffix=os.path.splitext(dst)[1])


def import_baselines(out: str, source: str, methods: tuple[str, ...], seeds: int,
                     log: Callable[[str], None] = print) -> list[tuple[str, int]]:
    """Copy into ``out`` each run of ``methods`` but ChronoGEM, seeds 0 .. ``seeds`` - 1, that ``source``
    has measured and ``out`` lacks (neither its goal set nor its metrics): its timing and goal set if there,
    its measured coordinates and roots, then its metrics (last: a run counts as done once its metrics are
    there), each record naming the folder it came from (``copied_from``). Check the source first
    (``check_baseline_source``). Returns the (method, seed) copied."""
    copied = []
    for method in methods:
        if method == "chronogem":
            continue
        for seed in range(seeds):
            held = os.path.exists(metrics_path(out, method, seed)) or os.path.exists(dataset_path(out, method, seed))
            if held or not os.path.exists(metrics_path(source, method, seed)):
                continue  # out's own run (measured or not) is kept
            for where in (timing_path, coords_path, roots_path, dataset_path):
                if os.path.exists(where(source, method, seed)):
                    _copy(where(source, method, seed), where(out, method, seed))
            with open(metrics_path(source, method, seed)) as f:
                record = json.load(f)
            os.makedirs(os.path.dirname(metrics_path(out, method, seed)), exist_ok=True)
            write_json(metrics_path(out, method, seed), {**record, "copied_from": record.get("copied_from", source)})
            copied.append((method, seed))
            log(f"{method} seed {seed}: taken from {source}")
    return copied
