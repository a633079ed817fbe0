"""Rollouts of a policy in the env, as torch sees them: one demonstration (``Trajectory``: an expert's, or
recorded actions replayed from a state), and a batch of rollouts of a goal-conditioned policy pursuing
targets in turn (``pursue``: it moves on once within eps of the current target or after a budget of steps),
which imitation, rendering and the tests share."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor

from c3po.expert import REWARDED, ForwardReward, ForwardTask, forward_reward
from c3po.goals import body_points, goal_distance, goal_layout
from c3po.policy import call_policy
from chronogem import bridge
from chronogem.agents.rollout import policy_rollout
from chronogem.envs import Env, State

GoalConditioned = Callable[[Tensor, Tensor], Tensor]  # (obs (num, d), goal (num, d)) -> (num, action_dim)


@dataclasses.dataclass
class Trajectory:
    """One demonstration: states 0..T and the T actions between them."""

    obs: np.ndarray  # (T + 1, obs_dim) env observations (the body positions: C3PO's goal space)
    qpos: np.ndarray  # (T + 1, nq); the maze: its point (T + 1, 2)
    qvel: np.ndarray  # (T + 1, nv); the maze: empty (T + 1, 0)
    actions: np.ndarray  # (T, action_dim)
    rewards: np.ndarray  # (T,) the forward reward (zeros where the env has none)

    @property
    def ret(self) -> float:
        """The return: the sum of the rewards."""
        return float(np.sum(self.rewards))

    def __len__(self) -> int:
        return len(self.actions)


_step = jax.jit(lambda env, state, action: env.step(state, action), static_argnums=0)
# A batch of starts, start i = reset(keys[i], 1): the same state whether it is drawn alone or in a batch.
_starts = jax.jit(
    lambda env, keys: jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]),
                                             jax.vmap(lambda k: env.reset(k, 1))(keys)),
    static_argnums=0)


def starts(env: Env, seeds: Sequence[int]) -> State:
    """The initial states of env seeds ``seeds``: state i is ``env.reset(jax.random.key(seeds[i]), 1)``."""
    keys = jnp.stack([jax.random.key(int(s)) for s in seeds])
    return _starts(env, keys)


def _positions(state: State) -> tuple[Tensor, Tensor]:
    """(qpos, qvel) of a batch as torch tensors (the maze: its point and an empty velocity)."""
    p = state.physics
    if "qpos" in p:
        return bridge.to_torch(p["qpos"]), bridge.to_torch(p["qvel"])
    pos = bridge.to_torch(p["pos"])
    return pos, pos[:, :0]


def _reward_of(env: Env) -> ForwardReward | None:
    return forward_reward(env) if env.name in REWARDED else None


def _trajectory(env: Env, states: list[State], actions: list[Tensor]) -> Trajectory:
    """The Trajectory of row 0 of a recorded sequence of batched states (T + 1) and actions (T)."""
    obs = torch.stack([bridge.to_torch(s.obs)[0] for s in states]).cpu()
    pv = [_positions(s) for s in states]
    qpos = torch.stack([q[0] for q, _ in pv]).cpu()
    qvel = torch.stack([v[0] for _, v in pv]).cpu()
    acts = torch.stack([a.reshape(-1, a.shape[-1])[0] for a in actions]).cpu().to(torch.float32)
    reward = _reward_of(env)
    rewards = (reward(qpos[:-1], qpos[1:], qvel[1:], acts)["reward"] if reward is not None
               else torch.zeros(len(acts)))
    return Trajectory(obs.numpy(), qpos.numpy(), qvel.numpy(), acts.numpy(), rewards.numpy())


def expert_trajectory(expert: Callable[[Tensor], Tensor], env: Env, steps: int = 300, seed: int = 0) -> Trajectory:
    """The expert's deterministic demonstration of ``steps`` steps from the start of env seed ``seed``
    (the same start as ``starts(env, [seed])``). ``expert`` maps ForwardTask observations to actions."""
    task = ForwardTask(env, terminate_when_unhealthy=False)
    start = starts(env, [seed])
    velocity = torch.zeros(1, device=_positions(start)[0].device)  # forward velocity over the last step

    def act(state: State) -> Tensor:
        # ForwardTask.observe, in torch: its jitted step would compile the body once more per task object.
        qpos, qvel = _positions(state)
        return expert(torch.cat([qpos[:, task.skip:], qvel, velocity[:, None]], -1))

    states, actions = [start], []
    for state, action, nxt in policy_rollout(lambda s, a: _step(env, s, a), start, act, steps):
        velocity = (_positions(nxt)[0][:, 0] - _positions(state)[0][:, 0]) / task.reward_fn.dt  # act reads it
        states.append(nxt), actions.append(action)
    return _trajectory(env, states, actions)


def replay_actions(env: Env, start: State, actions: np.ndarray) -> Trajectory:
    """The trajectory of ``actions`` (T, action_dim) from the single state ``start`` (num = 1), with the
    env's forward reward if it has one."""
    given = iter(bridge.to_host(actions, torch.float32))
    states, acts = [start], []
    for _, action, nxt in policy_rollout(lambda s, a: _step(env, s, a), start, lambda _: next(given)[None],
                                         len(actions)):
        states.append(nxt), acts.append(action)
    return _trajectory(env, states, acts)


@dataclasses.dataclass
class Pursuit:
    """A batch of ``num`` rollouts of a goal-conditioned policy pursuing targets in turn (``pursue``)."""

    obs: np.ndarray  # (T + 1, num, obs_dim) observations, the initial one first
    qpos: np.ndarray  # (T + 1, num, nq)
    actions: np.ndarray  # (T, num, action_dim)
    rewards: np.ndarray | None  # (T, num) the env's forward reward, if it has one
    target: np.ndarray  # (T, num) int: the target pursued during each step
    distance: np.ndarray  # (T, num): C3PO's distance to that target after the step
    reached: np.ndarray  # (T, num) bool: within eps of it after the step
    num_targets: int

    @property
    def returns(self) -> np.ndarray:
        """(num,) the return of each rollout (NaN without a reward)."""
        if self.rewards is None:
            return np.full(self.obs.shape[1], np.nan)
        return self.rewards.sum(0)

    def target_min_distance(self) -> np.ndarray:
        """(num, num_targets) the smallest distance to each target while it was pursued (inf: never)."""
        out = np.full((self.obs.shape[1], self.num_targets), np.inf)
        for t in range(self.target.shape[0]):
            rows = np.arange(self.target.shape[1])
            k = self.target[t]
            out[rows, k] = np.minimum(out[rows, k], self.distance[t])
        return out


def pursue(policy: GoalConditioned, env: Env, targets: Any, steps: int, budget: int, eps: float | None = None,
           start: State | None = None, seeds: Sequence[int] = (0,)) -> Pursuit:
    """Roll ``policy`` out for ``steps`` steps from ``start`` (a batch of states; default the starts of env
    ``seeds``), every rollout pursuing ``targets`` (K, obs_dim) in turn: it moves to the next target once
    within ``eps`` of the current one (if ``eps`` is given) or after ``budget`` steps on it, and stays on
    the last one. Actions come from ``policy(obs, goal)`` with torch tensors (num, obs_dim)."""
    if budget < 1 or steps < 1:
        raise ValueError(f"pursue: budget and steps must be >= 1, got {budget}, {steps}")
    layout = goal_layout(env)
    state = starts(env, seeds) if start is None else start
    obs = bridge.to_torch(state.obs)
    goals = bridge.to_host(targets, torch.float32).to(obs.device)
    if goals.ndim != 2 or goals.shape[1] != env.obs_dim or len(goals) == 0:
        raise ValueError(f"pursue: targets must be (K, {env.obs_dim}), got {tuple(goals.shape)}")
    reward = _reward_of(env)
    num, last = obs.shape[0], len(goals) - 1
    k = torch.zeros(num, dtype=torch.int64, device=obs.device)
    on_target = torch.zeros_like(k)
    threshold = torch.tensor(-math.inf if eps is None else float(eps), device=obs.device)
    q, v = _positions(state)
    rec: dict[str, list[Tensor]] = {n: [] for n in ("obs", "qpos", "action", "reward", "target", "distance", "reached")}
    rec["obs"].append(obs), rec["qpos"].append(q)

    def act(_: State) -> Tensor:  # reads obs, v and k as the loop body leaves them
        return call_policy(policy, obs, goals[k], v, check_finite=False).to(obs.device)

    for _, action, nxt in policy_rollout(lambda s, a: _step(env, s, a), state, act, steps):
        goal = goals[k]
        next_obs = bridge.to_torch(nxt.obs)
        nq, nv = _positions(nxt)
        distance = goal_distance(body_points(layout, next_obs), body_points(layout, goal))
        reached = distance < threshold
        if reward is not None:
            rec["reward"].append(reward(q, nq, nv, action)["reward"])
        for name, value in (("obs", next_obs), ("qpos", nq), ("action", action), ("target", k),
                            ("distance", distance), ("reached", reached)):
            rec[name].append(value)
        on_target = on_target + 1
        advance = reached | (on_target >= budget)
        k = torch.clamp(k + advance.to(k.dtype), max=last)
        on_target = torch.where(advance, torch.zeros_like(on_target), on_target)
        obs, q, v = next_obs, nq, nv
    out = {n: torch.stack(v).cpu().numpy() for n, v in rec.items() if v}
    return Pursuit(out["obs"], out["qpos"], out["action"], out.get("reward"), out["target"], out["distance"],
                   out["reached"], len(goals))
