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
- ``entropy_weights`` / ``ewga``: the paper's Entropy Weighted Goal Achievement of an AUC matrix.

Cross-validation over several policies and goal sets is ``c3po.crossval``, its report ``c3po.report``.

Distances are the success criterion's: max over bodies of the squared distance to the goal, in squared
units of the maze's 200-wide square, squared metres for the bodies.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import jax
import numpy as np
import torch
from torch import Tensor

from c3po.goals import GoalTask, body_points, goal_distance
from c3po.policy import GoalPolicy, call_policy, load_policy
from chronogem import bridge, envs
from chronogem.agents import Collector, Policy
from chronogem.dataset import GoalSet
from chronogem.envs import Env

# (obs (num, obs_dim), goal (num, obs_dim)) -> action (num, action_dim): what ``load_policy`` returns, or any
# callable of that shape (a scripted oracle, a baseline).
GoalPolicyFn = Callable[[Tensor, Tensor], Tensor]



# -- one rollout per goal ------------------------------------------------------------------------------


def make_evaluator(env: Env, goals: Tensor, episode_length: int, key: jax.Array,
                   device: torch.device | str | None = None, observe_velocity: bool = True) -> Collector:
    """A collector with one env per goal (env i pursues goal i), never terminating. Build it once and pass
    it to ``evaluate_success`` as often as needed: it compiles once. Its observations hold the env's
    velocities unless ``observe_velocity`` is false (``evaluate_policy`` gives them to the policies that
    take them; a trainer's evaluator observes what its learner does)."""
    eps = torch.zeros((), dtype=torch.float32, device=device)  # distance < 0 never holds: no termination
    task = GoalTask(env, goals.detach().cpu().numpy(), eps, sequential=True, observe_velocity=observe_velocity)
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
    """(eps_min, eps_max) for ``env_name`` (``envs.spec(env_name).eps_range``)."""
    return envs.spec(env_name).eps_range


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


def goal_array(goals: Any) -> Tensor:
    """(G, obs_dim) float32 CPU tensor of a GoalSet, a tensor or an array."""
    obs = goals.obs if isinstance(goals, GoalSet) else goals
    x = bridge.to_host(obs, torch.float32)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"evaluation goals must be (num_goals, obs_dim), got shape {tuple(x.shape)}")
    return x


def flat_policy(policy: GoalPolicyFn, task: GoalTask) -> Policy:
    """The evaluator's interface (its task's policy observations -> actions) of an (obs, goal) policy, or
    (obs, goal, velocity) for a C3PO policy that observes velocities."""
    def act(x: Tensor) -> Tensor:
        obs, goal = task.split_obs(x)
        return torch.as_tensor(call_policy(policy, obs, goal, task.velocity(x), check_finite=False))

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
    goals = goal_array(eval_goals)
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
    if getattr(policy, "velocity_dim", 0) and not evaluator.task.velocity_dim:
        raise ValueError("evaluate_policy: the policy observes velocities, the evaluator does not (build it with "
                         "make_evaluator's default observe_velocity=True)")
    act = flat_policy(policy, evaluator.task)
    distances = np.stack([rollout_distances(evaluator, act, jax.random.key(s))[0].cpu().numpy() for s in seeds])
    eps = np.asarray(eps, np.float64).reshape(-1)
    return {"min_distance": distances, **summarize_distances(distances, eps), "eps": eps, "seeds": seeds,
            "episode_length": int(episode_length), "num_goals": len(goals)}


# -- cross-validation ------------------------------------------------------------------------------------


__all__ = ["GoalPolicyFn", "auc", "check_policy_env", "default_eps_range", "flat_policy",
           "entropy_weights", "eps_grid", "evaluate_policy", "evaluate_success", "ewga", "make_evaluator",
           "rollout_distances", "success_curve", "summarize_distances"]
