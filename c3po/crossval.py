"""Cross-validation (the paper's section "Effects of Data Quality"): every policy on every evaluation goal
set, the matrix of AUCs (``c3po.evaluate``), the entropy of each evaluation set
(``chronogem.metrics.entropy_upper_bound``, one ``EntropyConfig`` for all) and the EWGA of each policy.
Everything is checked and loaded (``prepare_inputs``) before anything is built or compiled."""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import os
from typing import Any, Callable, Literal, Mapping

import jax
import numpy as np
import torch
from torch import Tensor

from c3po.evaluate import (
    GoalPolicyFn,
    check_policy_env,
    entropy_weights,
    eps_grid,
    evaluate_policy,
    ewga,
    goal_array,
    make_evaluator,
)
from c3po.policy import GoalPolicy, load_policy
from chronogem import bridge, envs, validate
from chronogem.compare import goal_coordinates
from chronogem.dataset import GoalSet, load_goals, split
from chronogem.files import tuplify
from chronogem.metrics import EntropyConfig, entropy_upper_bound


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """How ``cross_validate`` evaluates (``c3po evaluate``'s options)."""

    episode_length: int = 128
    """T: steps of every evaluation episode (the paper: 128, the training episode length; >= 1)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds of the reset distribution (at least one, each >= 0): one episode per goal and seed, reported
    as mean and spread."""

    eps_min: float | None = None
    """Smallest threshold of the success curve (squared distance, > 0); None: the env's default
    (``envs.spec(env).eps_range``: the maze 1e-2, the bodies 1e-3 m^2)."""

    eps_max: float | None = None
    """Largest threshold of the success curve (> 0, above eps_min); None: the env's default (the maze 1e3,
    the bodies 10 m^2)."""

    num_eps: int = 33
    """Thresholds of the log-spaced grid the curves and their AUC are computed on (>= 2)."""

    num_train_goals: int = 4096
    """Goal files are split as C3PO training splits them (chronogem.dataset.split with these sizes and
    ``split_seed``), and the evaluation part is used: the goals a policy trained on that file never saw.
    At least 1."""

    num_eval_goals: int = 128
    """Evaluation goals taken from each goal file (the paper: 128; >= 1)."""

    split_seed: int = 0
    """Seed of that split (C3POConfig.seed of the training runs; >= 0)."""

    whole_file: bool = False
    """Evaluate on every goal of each file instead of its evaluation split."""

    entropy: EntropyConfig = EntropyConfig()
    """The entropy estimate of every evaluation set (the same density model and fit for all)."""

    entropy_of: Literal["eval", "file"] = "eval"
    """Which states give an evaluation set's entropy: "eval" (its evaluation goals) or "file" (every goal of
    the file it was taken from: more states, a steadier estimate of the same distribution)."""

    entropy_on: Literal["obs", "coordinates"] = "obs"
    """What the entropy is measured on: "obs" (the goals as observations, the space they are reached in) or
    "coordinates" (the env's intrinsic coordinates, ``Env.coordinates``: the joint positions, a free joint's
    orientation as a rotation vector; goal files only, from their physics states)."""

    entropy_max_states: int = 2**14
    """Entropy of at most this many states (>= 1; a random subset of larger sets, as in chronogem compare)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "episode_length", "num_train_goals", "num_eval_goals",
                                  "entropy_max_states")
        validate.integer_at_least(self, 2, "num_eps")
        validate.integer_at_least(self, 0, "split_seed")
        validate.require(self, "seeds", lambda v: isinstance(v, tuple) and len(v) > 0
                         and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v),
                         "a non-empty tuple of integers >= 0")
        for name in ("eps_min", "eps_max"):
            if getattr(self, name) is not None:
                validate.positive(self, name)
        validate.boolean(self, "whole_file")
        validate.instance(self, "entropy", EntropyConfig)
        validate.one_of(self, "entropy_of", ("eval", "file"))
        validate.one_of(self, "entropy_on", ("obs", "coordinates"))


@dataclasses.dataclass
class EvalInputs:
    """What ``prepare_inputs`` checked and loaded; nothing is built or compiled yet."""

    env: str
    """The env's registered name."""

    env_overrides: dict[str, Any]
    """Overrides to build the env with (the same for every policy and goal set)."""

    policies: dict[str, GoalPolicyFn]
    """Name -> (obs, goal) -> action."""

    eval_goals: dict[str, Tensor]
    """Evaluation set name -> goals (G, obs_dim)."""

    entropy_states: dict[str, Tensor]
    """Evaluation set name -> the states its entropy is measured on (n, obs_dim)."""

    sources: dict[str, str]
    """Policy or evaluation set name -> where it came from (a path, or "given")."""


def _plain(x: Any) -> Any:
    """A JSON-normal form (tuples become lists), so overrides compare equal however they were stored."""
    return json.loads(json.dumps(x, sort_keys=True, default=str))


def _subsample(x: Tensor, limit: int) -> Tensor:
    if x.shape[0] <= limit:
        return x
    return x[torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(0))[:limit]]


def evaluation_states(source: Any, config: EvalConfig, env: envs.Env | None = None) -> tuple[Tensor, Tensor]:
    """(goals, entropy states) of one evaluation set: of a GoalSet, its evaluation split (all of it with
    ``config.whole_file``); of a tensor or array, all of it. The entropy is measured on those goals, or
    with ``config.entropy_of`` = "file" on the whole set, at most ``config.entropy_max_states`` of them;
    with ``config.entropy_on`` = "coordinates" on their coordinates in ``env`` (a GoalSet's only)."""
    if isinstance(source, GoalSet):
        chosen = source if config.whole_file else split(source, config.num_train_goals, config.num_eval_goals,
                                                        config.split_seed)[1]
        whole: Any = source
    else:
        if config.entropy_on == "coordinates":
            raise ValueError("the entropy on coordinates needs a goal file (its physics states), not an array")
        chosen = whole = goal_array(source)
    measured = chosen if config.entropy_of == "eval" else whole
    if config.entropy_on == "coordinates":
        if env is None:
            raise ValueError("the entropy on coordinates needs the env")
        states = torch.as_tensor(goal_coordinates(measured, env))
    else:
        states = goal_array(measured)
    return goal_array(chosen), _subsample(states, config.entropy_max_states)


def _load_policies(policies: Mapping[str, str | GoalPolicyFn], env: str, device: torch.device | str | None,
                   overrides: list[tuple[str, Any]], sources: dict[str, str], obs_dims: set[int]) -> dict[str, GoalPolicyFn]:
    loaded: dict[str, GoalPolicyFn] = {}
    for name, policy in policies.items():
        sources[name] = policy if isinstance(policy, str) else "given"
        if isinstance(policy, str):
            policy = load_policy(policy, device)  # FileNotFoundError / ValueError with the path
        if isinstance(policy, GoalPolicy):
            check_policy_env(policy, env, f"policy {name!r} ({sources[name]})")
            overrides.append((f"policy {name!r}", policy.meta.get("env_overrides") or {}))
            obs_dims.add(policy.obs_dim)
        loaded[name] = policy
    return loaded


def _load_eval_sets(eval_sets: Mapping[str, Any], env: str, config: EvalConfig, overrides: list[tuple[str, Any]],
                    sources: dict[str, str], obs_dims: set[int]) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
    goals: dict[str, Tensor] = {}
    entropy_states: dict[str, Tensor] = {}
    for name, source in eval_sets.items():
        sources[name] = source if isinstance(source, str) else "given"
        if isinstance(source, str):
            source = load_goals(source, env=env)
        if isinstance(source, GoalSet):
            if source.env != env:
                raise ValueError(f"evaluation set {name!r} is for env {source.env!r}, not {env!r}")
            overrides.append((f"evaluation set {name!r}", source.meta.get("env_overrides") or {}))
        made = (envs.make(env, **dict(tuplify(source.meta.get("env_overrides") or {})))
                if config.entropy_on == "coordinates" and isinstance(source, GoalSet) else None)
        try:
            goals[name], entropy_states[name] = evaluation_states(source, config, made)
        except ValueError as err:
            raise ValueError(f"evaluation set {name!r} ({sources[name]}): {err} (set the split's sizes, or "
                             "evaluate on the whole file)") from err
        obs_dims.add(goals[name].shape[1])
    return goals, entropy_states


def prepare_inputs(env: str, policies: Mapping[str, str | GoalPolicyFn], eval_sets: Mapping[str, Any],
                   config: EvalConfig = EvalConfig(), env_overrides: dict[str, Any] | None = None,
                   device: torch.device | str | None = None) -> EvalInputs:
    """Check and load everything ``cross_validate`` needs, before anything is built or compiled: a missing
    policy or goal file, a policy trained on another env, a goal file for another env, env overrides that
    differ between them, a file too small for the split: each a clear error.

    ``policies``: name -> a C3PO run folder or policy file, or an (obs, goal) -> action callable.
    ``eval_sets``: name -> a goal file path or a GoalSet (a dataset: its evaluation split is used, see
    ``EvalConfig.num_train_goals``; with ``config.whole_file`` all of it), or a tensor / array (G, obs_dim)
    used as it is."""
    if env not in envs.NAMES:
        raise ValueError(f"unknown env {env!r}; valid names: {', '.join(envs.NAMES)}")
    if not policies or not eval_sets:
        raise ValueError("cross-validation needs at least one policy and one evaluation goal set")
    if config.entropy_of not in ("eval", "file"):
        raise ValueError(f"EvalConfig.entropy_of must be 'eval' or 'file', got {config.entropy_of!r}")
    if config.episode_length < 1 or not config.seeds:
        raise ValueError("EvalConfig: episode_length must be >= 1 and seeds non-empty")
    overrides: list[tuple[str, Any]] = [] if env_overrides is None else [("the given env overrides", env_overrides)]
    sources: dict[str, str] = {}
    obs_dims: set[int] = set()
    loaded = _load_policies(policies, env, device, overrides, sources, obs_dims)
    goals, entropy_states = _load_eval_sets(eval_sets, env, config, overrides, sources, obs_dims)
    if len(obs_dims) > 1:
        raise ValueError(f"policies and goal sets disagree on the observation size: {sorted(obs_dims)}")
    # Compared as the env's identity: an engine given for the evaluation is no difference (envs.ENGINE_FIELDS).
    distinct = {json.dumps(_plain(envs.identity_overrides(o)), sort_keys=True) for _, o in overrides}
    if len(distinct) > 1:
        listing = "; ".join(f"{who}: {_plain(envs.identity_overrides(o))}" for who, o in overrides)
        raise ValueError(f"env overrides differ (policies must be evaluated on the env they and the goals were "
                         f"made in): {listing}")
    chosen_overrides = tuplify(_plain({**envs.identity_overrides(overrides[0][1]),
                                       **envs.engine_overrides(env_overrides)})) if overrides else {}
    return EvalInputs(env, chosen_overrides, loaded, goals, entropy_states, sources)


def run_cross_validation(inputs: EvalInputs, config: EvalConfig = EvalConfig(),
                         entropies: Mapping[str, float] | None = None, device: torch.device | str | None = None,
                         log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every policy of ``inputs`` on every evaluation set (``evaluate_policy``; one compiled evaluator per
    set), the entropy of every set (``entropies`` if given, in nats, else ``entropy_upper_bound`` with
    ``config.entropy``) and the EWGA of every policy. See ``cross_validate`` for what it returns."""
    log = log or (lambda message: None)
    sets = list(inputs.eval_goals)
    eps = eps_grid(inputs.env, config.eps_min, config.eps_max, config.num_eps)
    # The entropies first: a set too small for the estimate fails before the rollouts, not after them.
    if entropies is not None:
        missing = sorted(set(sets) - set(entropies))
        if missing:
            raise ValueError(f"no entropy given for evaluation set(s) {missing}")
        entropy = {s: float(entropies[s]) for s in sets}
        entropy_se = {s: math.nan for s in sets}
    else:
        fits = {s: entropy_upper_bound(inputs.entropy_states[s], config.entropy) for s in sets}
        entropy = {s: fits[s]["cross_entropy"] for s in sets}
        entropy_se = {s: fits[s]["standard_error"] for s in sets}
        log("entropy upper bounds (nats): " + ", ".join(f"{s} {entropy[s]:.3g}" for s in sets))
    device = bridge.learner_device(device)
    env = envs.make(inputs.env, **inputs.env_overrides)
    policies = {n: p.to(device) if isinstance(p, GoalPolicy) else p for n, p in inputs.policies.items()}
    names = list(policies)
    per: dict[str, dict[str, dict[str, Any]]] = {n: {} for n in names}
    for s in sets:
        goals = inputs.eval_goals[s]
        evaluator = make_evaluator(env, goals, config.episode_length, jax.random.key(0), device)
        for n in names:
            per[n][s] = evaluate_policy(policies[n], env, goals, config.episode_length, config.seeds, eps,
                                        device, evaluator)
            log(f"{n} on {s}: AUC {per[n][s]['auc_mean']:.3f} ± {per[n][s]['auc_std']:.2g}")
    h = np.array([entropy[s] for s in sets])
    auc_seeds = np.array([[per[n][s]["auc"] for s in sets] for n in names])  # (P, S, seeds)
    matrix = auc_seeds.mean(-1)
    ddof = 1 if len(config.seeds) > 1 else 0
    ewga_seeds = np.stack([ewga(auc_seeds[..., k], h) for k in range(auc_seeds.shape[-1])], -1)  # (P, seeds)
    return {
        "env": inputs.env, "env_overrides": inputs.env_overrides, "policies": names, "eval_sets": sets,
        "sources": dict(inputs.sources), "num_goals": {s: len(inputs.eval_goals[s]) for s in sets},
        "seeds": list(config.seeds), "episode_length": config.episode_length, "eps": eps,
        "auc": matrix, "auc_std": auc_seeds.std(-1, ddof=ddof), "auc_per_seed": auc_seeds,
        "curve_mean": np.array([[per[n][s]["curve_mean"] for s in sets] for n in names]),  # (P, S, E)
        "curve_std": np.array([[per[n][s]["curve_std"] for s in sets] for n in names]),
        "min_distance": {n: {s: per[n][s]["min_distance"] for s in sets} for n in names},  # (seeds, G) each
        "entropy": entropy, "entropy_standard_error": entropy_se, "entropy_weights": entropy_weights(h),
        "ewga": ewga(matrix, h), "ewga_std": ewga_seeds.std(-1, ddof=ddof),
        "config": dataclasses.asdict(config), "device": str(device), "jax_device": str(jax.devices()[0]),
    }


def cross_validate(policies: Mapping[str, str | GoalPolicyFn], eval_sets: Mapping[str, Any], env: str,
                   config: EvalConfig = EvalConfig(), *, env_overrides: dict[str, Any] | None = None,
                   entropies: Mapping[str, float] | None = None, device: torch.device | str | None = None,
                   log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The paper's cross-validation: every policy (name -> run folder, policy file or callable) on every
    evaluation set (name -> goal file, GoalSet or (G, obs_dim) goals; see ``prepare_inputs``), all checked
    before anything compiles.

    Returns a dict (numpy arrays; P policies, S sets, E thresholds): ``policies``, ``eval_sets`` (the row
    and column names), ``auc`` (P, S) mean over seeds, ``auc_std`` (P, S), ``auc_per_seed`` (P, S, seeds),
    ``curve_mean`` / ``curve_std`` (P, S, E), ``eps`` (E,), ``min_distance`` {policy: {set: (seeds, G)}},
    ``entropy`` {set: nats}, ``entropy_weights`` (S,), ``ewga`` (P,) and ``ewga_std`` (P,) (over seeds),
    and the settings (``env``, ``env_overrides``, ``seeds``, ``episode_length``, ``config``, devices)."""
    inputs = prepare_inputs(env, policies, eval_sets, config, env_overrides, device)
    return run_cross_validation(inputs, config, entropies, device, log)


def training_settings(policy_paths: Mapping[str, str]) -> dict[str, dict[str, Any]]:
    """For each policy given as a path, the settings its C3PO run was trained with that evaluation should
    repeat, from the run's ``config.json``: {"episode_length" | "num_train_goals" | "num_eval_goals" |
    "seed": {policy name: value}}. Policies without a ``config.json`` (a bare policy file) are left out."""
    keys = ("episode_length", "num_train_goals", "num_eval_goals", "seed")
    found: dict[str, dict[str, Any]] = {k: {} for k in keys}
    for name, path in policy_paths.items():
        folder = path if os.path.isdir(path) else os.path.dirname(path)
        file = os.path.join(folder, "config.json")
        if not os.path.isfile(file):
            continue
        try:
            with open(file) as f:
                saved = json.load(f).get("config", {})
            saved = {**saved.pop("sac", {}), **saved}  # the SAC learner's settings (the seed) nest under "sac"
        except (OSError, json.JSONDecodeError, AttributeError, TypeError) as err:
            raise ValueError(f"{file}: unreadable C3PO run config ({type(err).__name__}: {err})") from err
        for k in keys:
            if k in saved:
                found[k][name] = saved[k]
    return found


def compare_eval_sets(folder: str) -> dict[str, str]:
    """The goal sets of a ``chronogem compare`` output folder, ``FOLDER/goals/METHOD_seedS.npz``, as
    {"METHOD_seedS": path}, sorted by name."""
    files = sorted(glob.glob(os.path.join(folder, "goals", "*.npz")))
    if not files:
        raise FileNotFoundError(f"no goal sets under {os.path.join(folder, 'goals')} (expected the output folder "
                                "of `chronogem compare`)")
    return {os.path.splitext(os.path.basename(f))[0]: f for f in files}

__all__ = ["EvalConfig", "EvalInputs", "compare_eval_sets", "cross_validate", "evaluation_states", "prepare_inputs",
           "run_cross_validation", "training_settings"]
