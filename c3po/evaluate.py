"""Goal-reaching evaluation: success at thresholds, success-vs-eps curves and their area, cross-validation
of policies across evaluation goal sets, and the paper's Entropy Weighted Goal Achievement (EWGA).

An evaluation episode runs the full ``episode_length`` steps (the evaluator's task never terminates, its
eps is 0) and records the smallest distance to its goal reached on the way; success at a threshold eps is
"that smallest distance is below eps", which is exactly whether a training episode with that eps would have
ended in success. One rollout thus gives success at every threshold at once.

On top of that rollout (``rollout_distances``):

- ``success_curve``: the fraction of goals reached within eps, over a log-spaced grid (``eps_grid``): the
  paper's success-vs-eps curves;
- ``auc``: the area under that curve over log(eps), divided by the grid's log-width, so in [0, 1];
- ``evaluate_policy``: one policy on one goal set, one episode per goal and seed, from the env's reset
  distribution, deterministic actions;
- ``cross_validate``: every policy on every evaluation set (the paper's section "Effects of Data Quality"),
  the matrix of AUCs, the entropy of each evaluation set (``chronogem.metrics.entropy_upper_bound``, one
  ``EntropyConfig`` for all) and ``ewga``;
- ``write_report``: ``table.md``, ``success_curves.png``, ``ewga.png`` and ``results.json``.

Distances are the success criterion's: max over bodies of the squared distance to the goal, in squared
units of the maze's 200-wide square, squared metres for the bodies.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import os
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np
import torch
from torch import Tensor

from c3po.goals import GoalTask, body_points, goal_distance
from c3po.policy import GoalPolicy, load_policy
from chronogem import validate
from chronogem.agents import Collector, Policy
from chronogem.dataset import GoalSet, load_goals, split
from chronogem.envs import Env
from chronogem.files import tuplify, write_text
from chronogem.metrics import EntropyConfig

# (obs (num, obs_dim), goal (num, obs_dim)) -> action (num, action_dim): what ``load_policy`` returns, or any
# callable of that shape (a scripted oracle, a baseline).
GoalPolicyFn = Callable[[Tensor, Tensor], Tensor]

# The default eps range of each env, in the criterion's squared distance. The maze: from 0.1 units (a tenth
# of the largest step) to 31.6 units (about a room of the compact layout, a sixth of the 200-wide square),
# eps 1e-2 to 1e3. The bodies: squared metres, from 3 cm (every body part within 3 cm of its goal position)
# to 3.2 m, eps 1e-3 to 10.
EPS_RANGE: dict[str, tuple[float, float]] = {"maze": (1e-2, 1e3)}
BODY_EPS_RANGE: tuple[float, float] = (1e-3, 1e1)


# -- one rollout per goal ------------------------------------------------------------------------------


def make_evaluator(env: Env, goals: Tensor, episode_length: int, key: jax.Array,
                   device: torch.device | str | None = None) -> Collector:
    """A collector with one env per goal (env i pursues goal i), never terminating. Build it once and pass
    it to ``evaluate_success`` as often as needed: it compiles once."""
    eps = torch.zeros((), dtype=torch.float32, device=device)  # distance < 0 never holds: no termination
    task = GoalTask(env, goals.detach().cpu().numpy(), eps, sequential=True)
    return Collector(task, len(goals), episode_length, key, device)


@torch.no_grad()
def rollout_distances(evaluator: Collector, policy: Policy, key: jax.Array) -> tuple[Tensor, Tensor]:
    """Roll ``policy`` (policy observations (num, 2 * obs_dim) -> actions) out from a fresh reset with
    ``key`` for one episode towards every goal. Returns device tensors (num_goals,): the smallest and the
    last squared distance to each goal (inf for an env that diverged before its first finite step)."""
    task = evaluator.task
    if not isinstance(task, GoalTask) or not task.sequential or bool(task.eps != 0):
        raise ValueError("evaluate_success: build the collector with make_evaluator")
    evaluator.reset(key)
    best = torch.full((evaluator.num_envs,), float("inf"), device=evaluator.device)
    last = best
    for _ in range(evaluator.episode_length):
        batch = evaluator.collect(policy)
        obs, goal = task.split_obs(batch["next_obs"])
        distance = goal_distance(body_points(task.layout, obs), body_points(task.layout, goal))
        last = torch.where(batch["keep"], distance, last)  # a diverged env keeps its last finite distance
        best = torch.minimum(best, last)
    return best, last


@torch.no_grad()
def evaluate_success(evaluator: Collector, policy: Policy, key: jax.Array, eps: Tensor) -> dict[str, Tensor]:
    """Roll ``policy`` (policy observations (num, 2 * obs_dim) -> actions) out from a fresh reset with
    ``key`` for one episode towards every goal. Returns device tensors: ``success`` (len(eps),) the
    fraction of goals reached within each threshold of ``eps`` (k,), and the means over goals of the
    smallest (``min_distance``) and the last (``final_distance``) squared distance."""
    best, last = rollout_distances(evaluator, policy, key)
    eps = torch.as_tensor(eps, dtype=torch.float32, device=best.device).reshape(-1)
    return {"success": (best[None, :] < eps[:, None]).float().mean(1), "min_distance": best.mean(),
            "final_distance": last.mean()}


# -- curves, areas, EWGA (pure functions of numbers) ----------------------------------------------------


def default_eps_range(env_name: str) -> tuple[float, float]:
    """(eps_min, eps_max) for ``env_name``: ``EPS_RANGE`` for the maze, ``BODY_EPS_RANGE`` otherwise."""
    return EPS_RANGE.get(env_name, BODY_EPS_RANGE)


def eps_grid(env_name: str, eps_min: float | None = None, eps_max: float | None = None,
             num: int = 33) -> np.ndarray:
    """(num,) thresholds log-spaced from ``eps_min`` to ``eps_max`` (both included); a bound left None is
    the env's default (``default_eps_range``)."""
    lo, hi = default_eps_range(env_name)
    lo = lo if eps_min is None else float(eps_min)
    hi = hi if eps_max is None else float(eps_max)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ValueError(f"eps grid: need 0 < eps_min < eps_max, both finite, got {lo:g} and {hi:g}")
    if num < 2:
        raise ValueError(f"eps grid: need at least 2 thresholds, got {num}")
    return np.geomspace(lo, hi, num)


def success_curve(min_distance: Any, eps: Any) -> np.ndarray:
    """(E,) fraction of goals whose smallest distance ``min_distance`` (G,) is below each threshold of
    ``eps`` (E,) (strictly: the criterion |r| < eps). A non-finite distance (a diverged episode) never
    succeeds."""
    d = np.asarray(min_distance, np.float64).reshape(-1)
    e = np.asarray(eps, np.float64).reshape(-1)
    if d.size == 0:
        raise ValueError("success_curve: no goals")
    return (d[None, :] < e[:, None]).mean(1)


def auc(eps: Any, curve: Any) -> float:
    """The normalised area under a success curve over log(eps): the trapezoid rule on the grid ``eps`` (E,)
    (increasing, positive) against log(eps), divided by log(eps_max / eps_min). It is the curve's mean over
    the log-spaced thresholds, so in [0, 1] for success rates in [0, 1]: 1 if every goal is reached within
    the smallest eps, 0 if none within the largest; log(eps) so that each decade of tolerance counts the
    same (high-fidelity success, at small eps, would otherwise weigh nothing)."""
    x = np.log(np.asarray(eps, np.float64).reshape(-1))
    y = np.asarray(curve, np.float64).reshape(-1)
    if x.shape != y.shape or x.size < 2:
        raise ValueError(f"auc: need as many curve values as thresholds (at least 2), got {y.size} and {x.size}")
    if not np.all(np.diff(x) > 0):
        raise ValueError("auc: thresholds must be positive and increasing")
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)) / (x[-1] - x[0]))


def entropy_weights(entropies: Any) -> np.ndarray:
    """(S,) e^H(s) / sum_s' e^H(s'): a softmax of the entropies (nats), computed after subtracting the
    largest so that entropies of hundreds of nats (e^H overflows float64 above ~709) do not overflow."""
    h = np.asarray(entropies, np.float64).reshape(-1)
    if h.size == 0 or not np.isfinite(h).all():
        raise ValueError(f"entropy weights: need finite entropies, got {h.tolist()}")
    w = np.exp(h - h.max())
    return w / w.sum()


def ewga(auc_matrix: Any, entropies: Any) -> np.ndarray:
    """Entropy Weighted Goal Achievement (the paper's section "Effects of Data Quality"):

        EWGA(m) = sum_s e^H(s) AUC(m, s) / sum_s e^H(s)

    for ``auc_matrix`` (P, S) (policies x evaluation sets; a single row (S,) gives a 0-d result) and the
    entropies H (S,) of the evaluation sets in nats. Returns (P,). Computed with ``entropy_weights``, so
    large entropies are fine; a set whose entropy is far below the largest gets a weight near 0."""
    a = np.asarray(auc_matrix, np.float64)
    w = entropy_weights(entropies)
    if a.ndim not in (1, 2) or a.shape[-1] != w.shape[0]:
        raise ValueError(f"ewga: the AUC matrix {a.shape} needs one column per entropy ({w.shape[0]})")
    return a @ w


def summarize_distances(min_distance: Any, eps: Any) -> dict[str, Any]:
    """Curves and areas of per-seed smallest distances ``min_distance`` (seeds, G) on the grid ``eps``
    (E,): ``curve`` (seeds, E), ``auc`` (seeds,), their means over seeds and sample standard deviations
    (0 with one seed)."""
    d = np.asarray(min_distance, np.float64)
    if d.ndim != 2 or d.shape[0] < 1:
        raise ValueError(f"summarize_distances: need (seeds, goals) distances, got shape {d.shape}")
    curves = np.stack([success_curve(row, eps) for row in d])
    areas = np.array([auc(eps, c) for c in curves])
    ddof = 1 if d.shape[0] > 1 else 0
    return {"curve": curves, "auc": areas, "curve_mean": curves.mean(0), "curve_std": curves.std(0, ddof=ddof),
            "auc_mean": float(areas.mean()), "auc_std": float(areas.std(ddof=ddof))}


# -- a policy on a goal set -----------------------------------------------------------------------------


def check_policy_env(policy: GoalPolicy, env_name: str, where: str = "the policy") -> None:
    """A C3PO policy trained on another env is an error (its metadata says which env it learned on)."""
    trained_on = policy.meta.get("env")
    if trained_on != env_name:
        raise ValueError(f"{where} was trained on env {trained_on!r}, not {env_name!r}")


def _goal_array(goals: Any) -> Tensor:
    """(G, obs_dim) float32 CPU tensor of a GoalSet, a tensor or an array."""
    obs = goals.obs if isinstance(goals, GoalSet) else goals
    if isinstance(obs, Tensor):
        x = obs.detach().to("cpu", torch.float32)
    else:  # a copy: numpy views of JAX arrays are read-only, which torch warns about
        x = torch.from_numpy(np.array(obs, np.float32))
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"evaluation goals must be (num_goals, obs_dim), got shape {tuple(x.shape)}")
    return x


def _flat_policy(policy: GoalPolicyFn, obs_dim: int) -> Policy:
    """The evaluator's interface (policy observations (num, 2 * obs_dim) -> actions) of an (obs, goal)
    policy."""
    def act(x: Tensor) -> Tensor:
        return torch.as_tensor(policy(x[:, :obs_dim], x[:, obs_dim:]))

    return act


def evaluate_policy(policy: str | GoalPolicyFn, env: Env, eval_goals: Any, episode_length: int,
                    seeds: Sequence[int], eps: Any, device: torch.device | str | None = None,
                    evaluator: Collector | None = None) -> dict[str, Any]:
    """``policy`` (a C3PO run folder or policy file, or an (obs, goal) -> action callable) on every goal of
    ``eval_goals`` (GoalSet, tensor or array (G, obs_dim)): for each seed one episode of ``episode_length``
    steps per goal, from the env's reset distribution drawn with ``jax.random.key(seed)``, the policy's
    actions as given (C3PO policies are deterministic). The policy is called once per step with all G envs,
    row i pursuing goal i. ``evaluator`` (from ``make_evaluator`` on the same goals and length) saves
    the compilation when several policies meet the same goals.

    Returns numpy arrays and numbers: ``min_distance`` (seeds, G), ``curve`` (seeds, E), ``auc`` (seeds,),
    ``curve_mean`` / ``curve_std`` (E,), ``auc_mean`` / ``auc_std`` (over seeds), and ``eps``, ``seeds``,
    ``episode_length``, ``num_goals``."""
    goals = _goal_array(eval_goals)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("evaluate_policy: no seeds")
    if isinstance(policy, str):
        policy = load_policy(policy, device)
    if isinstance(policy, GoalPolicy):
        check_policy_env(policy, env.name)
    if evaluator is None:
        evaluator = make_evaluator(env, goals, episode_length, jax.random.key(0), device)
    elif evaluator.num_envs != len(goals) or evaluator.episode_length != episode_length:
        raise ValueError(f"evaluate_policy: the evaluator runs {evaluator.num_envs} goals for "
                         f"{evaluator.episode_length} steps, not {len(goals)} for {episode_length}")
    act = _flat_policy(policy, env.obs_dim)
    distances = np.stack([rollout_distances(evaluator, act, jax.random.key(s))[0].cpu().numpy() for s in seeds])
    eps = np.asarray(eps, np.float64).reshape(-1)
    return {"min_distance": distances, **summarize_distances(distances, eps), "eps": eps, "seeds": seeds,
            "episode_length": int(episode_length), "num_goals": len(goals)}


# -- cross-validation ------------------------------------------------------------------------------------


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
    (c3po.evaluate.EPS_RANGE: the maze 1e-2, the bodies 1e-3 m^2)."""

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

    entropy_of: str = "eval"
    """Which states give an evaluation set's entropy: "eval" (its evaluation goals) or "file" (every goal of
    the file it was taken from: more states, a steadier estimate of the same distribution)."""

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


def evaluation_states(source: Any, config: EvalConfig) -> tuple[Tensor, Tensor]:
    """(goals, entropy states) of one evaluation set: of a GoalSet, its evaluation split (all of it with
    ``config.whole_file``); of a tensor or array, all of it. The entropy is measured on those goals, or
    with ``config.entropy_of`` = "file" on the whole set, at most ``config.entropy_max_states`` of them."""
    if isinstance(source, GoalSet):
        chosen = source if config.whole_file else split(source, config.num_train_goals, config.num_eval_goals,
                                                        config.split_seed)[1]
        whole = _goal_array(source)
    else:
        chosen = whole = _goal_array(source)
    goals = _goal_array(chosen)
    return goals, _subsample(goals if config.entropy_of == "eval" else whole, config.entropy_max_states)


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
    from chronogem import envs

    if env not in envs.NAMES:
        raise ValueError(f"unknown env {env!r}; valid names: {', '.join(envs.NAMES)}")
    if not policies or not eval_sets:
        raise ValueError("cross-validation needs at least one policy and one evaluation goal set")
    if config.entropy_of not in ("eval", "file"):
        raise ValueError(f"EvalConfig.entropy_of must be 'eval' or 'file', got {config.entropy_of!r}")
    if config.episode_length < 1 or not config.seeds:
        raise ValueError("EvalConfig: episode_length must be >= 1 and seeds non-empty")
    overrides: list[tuple[str, Any]] = [] if env_overrides is None else [("the given env overrides", env_overrides)]
    loaded: dict[str, GoalPolicyFn] = {}
    sources: dict[str, str] = {}
    obs_dims: set[int] = set()
    for name, policy in policies.items():
        if isinstance(policy, str):
            sources[name] = policy
            policy = load_policy(policy, device)  # FileNotFoundError / ValueError with the path
        else:
            sources[name] = "given"
        if isinstance(policy, GoalPolicy):
            check_policy_env(policy, env, f"policy {name!r} ({sources[name]})")
            overrides.append((f"policy {name!r}", policy.meta.get("env_overrides") or {}))
            obs_dims.add(policy.obs_dim)
        loaded[name] = policy
    goals: dict[str, Tensor] = {}
    entropy_states: dict[str, Tensor] = {}
    for name, source in eval_sets.items():
        if isinstance(source, str):
            sources[name] = source
            source = load_goals(source, env=env)
        else:
            sources[name] = "given"
        if isinstance(source, GoalSet):
            if source.env != env:
                raise ValueError(f"evaluation set {name!r} is for env {source.env!r}, not {env!r}")
            overrides.append((f"evaluation set {name!r}", source.meta.get("env_overrides") or {}))
        try:
            goals[name], entropy_states[name] = evaluation_states(source, config)
        except ValueError as err:
            raise ValueError(f"evaluation set {name!r} ({sources[name]}): {err} (set the split's sizes, or "
                             "evaluate on the whole file)") from err
        obs_dims.add(goals[name].shape[1])
    if len(obs_dims) > 1:
        raise ValueError(f"policies and goal sets disagree on the observation size: {sorted(obs_dims)}")
    distinct = {json.dumps(_plain(o), sort_keys=True) for _, o in overrides}
    if len(distinct) > 1:
        listing = "; ".join(f"{who}: {_plain(o)}" for who, o in overrides)
        raise ValueError(f"env overrides differ (policies must be evaluated on the env they and the goals were "
                         f"made in): {listing}")
    chosen_overrides = tuplify(_plain(overrides[0][1])) if overrides else {}
    return EvalInputs(env, chosen_overrides, loaded, goals, entropy_states, sources)


def _default_device(device: torch.device | str | None) -> torch.device:
    platform = jax.devices()[0].platform
    return torch.device(device or ("cuda" if platform == "gpu" and torch.cuda.is_available() else "cpu"))


def run_cross_validation(inputs: EvalInputs, config: EvalConfig = EvalConfig(),
                         entropies: Mapping[str, float] | None = None, device: torch.device | str | None = None,
                         log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every policy of ``inputs`` on every evaluation set (``evaluate_policy``; one compiled evaluator per
    set), the entropy of every set (``entropies`` if given, in nats, else ``entropy_upper_bound`` with
    ``config.entropy``) and the EWGA of every policy. See ``cross_validate`` for what it returns."""
    from chronogem import envs
    from chronogem.metrics import entropy_upper_bound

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
    device = _default_device(device)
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
        except (OSError, json.JSONDecodeError, AttributeError) as err:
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


# -- the report ------------------------------------------------------------------------------------------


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


def _pm(mean: float, std: float) -> str:
    return "n/a" if not math.isfinite(mean) else f"{mean:.3f} ± {std:.2g}"


def report_table(results: dict[str, Any]) -> str:
    """The markdown report: the AUC matrix (rows: policies, columns: evaluation sets) with the EWGA of
    each policy, then each set's entropy and weight."""
    sets, names = results["eval_sets"], results["policies"]
    a, s = np.asarray(results["auc"]), np.asarray(results["auc_std"])
    lines = ["| policy \\ evaluation set | " + " | ".join(sets) + " | EWGA |", "|---|" + "---|" * (len(sets) + 1)]
    for i, n in enumerate(names):
        cells = [_pm(a[i, j], s[i, j]) for j in range(len(sets))]
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {_pm(results['ewga'][i], results['ewga_std'][i])} |")
    lines.append("| entropy (nats) | " + " | ".join(f"{results['entropy'][x]:.3g}" for x in sets) + " | |")
    lines.append("| weight e^H / sum e^H | " + " | ".join(f"{w:.3g}" for w in results["entropy_weights"]) + " | |")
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
            f"{'evaluation goals' if cfg['entropy_of'] == 'eval' else 'goal file'} (held-out cross-entropy of a "
            f"{entropy['density']} fitted on {entropy['train_fraction']:.0%} of them, one model for every set).\n\n"
            f"Goals per set: {', '.join(f'{k} {v}' for k, v in results['num_goals'].items())}.\n\n"
            + "\n".join(lines) + "\n")


def plot_success_curves(path: str, results: dict[str, Any]) -> None:
    """The paper's cross-validation figure: one panel per evaluation set, one line per policy (mean over
    seeds, the band one standard deviation), success against eps on a log axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chronogem.plots import save_png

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
    save_png(fig, path)
    plt.close(fig)


def plot_ewga(path: str, results: dict[str, Any]) -> None:
    """The paper's EWGA figure: one bar per policy, the error bar one standard deviation over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chronogem.plots import save_png

    names = results["policies"]
    fig, ax = plt.subplots(figsize=(max(3.5, 1.0 * len(names) + 1.5), 3.6))
    ax.bar(range(len(names)), results["ewga"], yerr=results["ewga_std"], capsize=4,
           color=[f"C{i}" for i in range(len(names))])
    ax.set_xticks(range(len(names)), names)
    ax.set_ylim(0, 1)
    ax.set_ylabel("EWGA (entropy-weighted AUC)")
    ax.set_title(f"{results['env']}: Entropy Weighted Goal Achievement", fontsize=9)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def read_training_metrics(run: str) -> dict[str, np.ndarray]:
    """The columns of a C3PO run's ``metrics.csv`` (``run``: the run folder or the file) as float arrays,
    empty cells as NaN. A missing or unreadable file is a clear error."""
    import csv

    file = run if run.endswith(".csv") else os.path.join(run, "metrics.csv")
    try:
        with open(file, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise FileNotFoundError(f"{file}: no C3PO training metrics ({err.strerror})") from err
    if not rows or "env_steps" not in rows[0]:
        raise ValueError(f"{file}: not a C3PO metrics file (no rows, or no env_steps column)")
    return {k: np.asarray([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows]) for k in rows[0]}


def plot_training_curves(path: str, runs: Mapping[str, str], title: str = "C3PO training") -> None:
    """Success rate (running, and the periodic evaluations at fixed eps where logged) and the curriculum's
    eps against environment steps, one colour per run (``runs``: name -> run folder)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from chronogem.plots import save_png

    fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(10, 3.6))
    for i, (name, run) in enumerate(runs.items()):
        m = read_training_metrics(run)
        steps = m["env_steps"]
        dots = "." if len(steps) < 30 else None  # a short run is a few points: show them
        ax_s.plot(steps, m["success_rate_running"], color=f"C{i}", lw=1.4, marker=dots,
                  label=f"{name}: running (at eps)")
        for j, col in enumerate(k for k in m if k.startswith("eval_success@")):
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
    save_png(fig, path)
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


__all__ = ["BODY_EPS_RANGE", "EPS_RANGE", "EvalConfig", "EvalInputs", "GoalPolicyFn", "REPORT_FILES", "auc",
           "check_policy_env", "compare_eval_sets", "cross_validate", "default_eps_range", "entropy_weights",
           "eps_grid", "evaluate_policy", "evaluate_success", "ewga", "make_evaluator", "plot_ewga",
           "plot_success_curves", "plot_training_curves", "prepare_inputs", "read_training_metrics", "report_table",
           "rollout_distances", "run_cross_validation", "success_curve", "summarize_distances", "training_settings",
           "write_report"]
