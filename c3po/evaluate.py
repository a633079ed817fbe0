"""Goal-reaching evaluation: every evaluation goal once, a deterministic policy, success at fixed thresholds.

An evaluation episode runs the full ``episode_length`` steps (the evaluator's task never terminates, its
eps is 0) and records the smallest distance to its goal reached on the way; success at a threshold eps is
"that smallest distance is below eps", which is exactly whether a training episode with that eps would have
ended in success. One rollout thus gives success at every threshold at once.
"""

from __future__ import annotations

import jax
import torch
from torch import Tensor

from c3po.goals import GoalTask, body_points, goal_distance
from chronogem.agents.sac import Collector, Policy
from chronogem.envs import Env


def make_evaluator(env: Env, goals: Tensor, episode_length: int, key: jax.Array,
                   device: torch.device | str | None = None) -> Collector:
    """A collector with one env per goal (env i pursues goal i), never terminating. Build it once and pass
    it to ``evaluate_success`` as often as needed: it compiles once."""
    eps = torch.zeros((), dtype=torch.float32, device=device)  # distance < 0 never holds: no termination
    task = GoalTask(env, goals.detach().cpu().numpy(), eps, sequential=True)
    return Collector(task, len(goals), episode_length, key, device)


@torch.no_grad()
def evaluate_success(evaluator: Collector, policy: Policy, key: jax.Array, eps: Tensor) -> dict[str, Tensor]:
    """Roll ``policy`` (policy observations (num, 2 * obs_dim) -> actions) out from a fresh reset with
    ``key`` for one episode towards every goal. Returns device tensors: ``success`` (len(eps),) the
    fraction of goals reached within each threshold of ``eps`` (k,), and the means over goals of the
    smallest (``min_distance``) and the last (``final_distance``) squared distance."""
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
    eps = torch.as_tensor(eps, dtype=torch.float32, device=best.device).reshape(-1)
    return {"success": (best[None, :] < eps[:, None]).float().mean(1), "min_distance": best.mean(),
            "final_distance": last.mean()}
