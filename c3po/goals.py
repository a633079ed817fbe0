"""The goal-conditioned view of any registered env: body points, the reward, the success criterion, and
``GoalTask``, the ``chronogem.agents.Task`` that SAC trains on.

A goal is an observation taken from a goal dataset, i.e. the positions of every body of the embodiment
(the maze: the point). With b_i the position of body i and g_i its position in the goal,

    r(s, g) = -max_i ||b_i - g_i||^2        success S(s, g, eps) = |r(s, g)| < eps

(the paper's section "C3PO"). The policy observes its env observation with the goal appended (and, with
``observe_velocity``, the env's generalised velocities between the two: positions alone do not say where a
body is going); the reward and the termination are computed in torch from the transition's observations,
whose last ``obs_dim`` columns are the goal, so the learner needs nothing but (obs, action, next_obs). ``eps`` is a 0-d tensor the task holds by
reference: the curriculum anneals it in place and the next reward sees the new value, eager or compiled.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from torch import Tensor

from chronogem import envs
from chronogem.envs import Env, State, take

@dataclasses.dataclass(frozen=True)
class GoalLayout:
    """Where the bodies sit in an env's observation."""

    num_bodies: int
    """B: bodies in the observation (the maze: 1, the point)."""

    coord: int
    """Coordinates per body (the maze: 2, the bodies: 3)."""

    torso_z: int | None
    """Column of the torso's height in the observation; None where there is no torso (the maze)."""

    @property
    def obs_dim(self) -> int:
        return self.num_bodies * self.coord


def goal_layout(env: Env | str) -> GoalLayout:
    """The body layout of ``env`` (an Env or a registered name): observations are the flattened
    coordinates of ``env.body_names``, in that order."""
    env = envs.make(env) if isinstance(env, str) else env
    bodies = len(env.body_names)
    if bodies < 1 or env.obs_dim % bodies:
        raise ValueError(f"{env.name}: obs_dim {env.obs_dim} is not a whole number of coordinates for the "
                         f"{bodies} bodies {env.body_names}")
    coord = env.obs_dim // bodies
    torso = getattr(getattr(env, "config", None), "torso", None)
    torso_z = coord * env.body_names.index(torso) + coord - 1 if torso in env.body_names else None
    return GoalLayout(bodies, coord, torso_z)


def body_points(env: Env | str | GoalLayout, obs: Tensor | jax.Array) -> Tensor | jax.Array:
    """(num, bodies, coord) body positions of observations (num, obs_dim): bodies (num, B, 3), the maze
    (num, 1, 2). Works on torch tensors and JAX arrays alike."""
    layout = env if isinstance(env, GoalLayout) else goal_layout(env)
    if obs.shape[-1] != layout.obs_dim:
        raise ValueError(f"body_points: observations must end in {layout.obs_dim} coordinates, got shape "
                         f"{tuple(obs.shape)}")
    return obs.reshape(*obs.shape[:-1], layout.num_bodies, layout.coord)


def goal_distance(points: Tensor, goal_points: Tensor) -> Tensor:
    """(num,) max over bodies of the squared distance ||b_i - g_i||^2, from (num, B, coord) positions
    and goals. This is -r(s, g)."""
    return ((points - goal_points) ** 2).sum(-1).amax(-1)


def success(distance: Tensor, eps: Tensor) -> Tensor:
    """(num,) bool S = |r| < eps, from ``goal_distance`` (num,) and a 0-d threshold tensor (data, so a
    compiled caller sees its current value)."""
    return distance < eps


RewardDistance = Callable[[Tensor, Tensor], Tensor]  # points (num, 2), goals (num, 2) -> (num,) distances


def goal_reward(next_obs: Tensor, layout: GoalLayout, eps: Tensor, fall_height: float | None = None,
                fall_penalty: float = 0.0, reward_distance: RewardDistance | None = None
                ) -> tuple[Tensor, Tensor, Tensor]:
    """Reward (num,), termination (num,) bool and distance (num,) of arriving at ``next_obs``
    (num, 2 * obs_dim + v) = (env observation, v velocities, goal). The reward is -goal_distance, minus ``fall_penalty``
    where the torso is below ``fall_height``; the episode terminates on success only (a fall is
    penalised, not ended: with negative rewards an ending would be a way out). With ``reward_distance`` (a
    one-body env, e.g. the maze's path length around its walls, ``c3po.geodesic.Geodesic``) the reward is
    minus that instead; success and the returned distance stay the straight-line ones."""
    d = layout.obs_dim
    points, goal_points = body_points(layout, next_obs[:, :d]), body_points(layout, next_obs[:, -d:])
    distance = goal_distance(points, goal_points)
    reward = -(distance if reward_distance is None else reward_distance(points[:, 0], goal_points[:, 0]))
    if fall_height is not None:
        fallen = next_obs[:, layout.torso_z] < fall_height
        reward = reward - fall_penalty * fallen.to(reward.dtype)
    return reward, success(distance, eps), distance


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GoalState:
    """A batch of env states, each with its goal."""

    env: State
    """The env's batched State."""

    goal: jax.Array
    """(num, obs_dim) the goal observation of each env."""

    goal_index: jax.Array
    """(num,) int32 index of each goal in the task's goal array."""


class GoalTask:
    """An env seen as a goal-reaching task (a ``chronogem.agents.Task``).

    ``reset`` draws, with its key, a fresh env state and a goal per env uniformly from ``goals`` (a JAX
    array on the device), so the Collector's in-graph reset of finished envs gives them fresh goals without
    leaving the device; with ``sequential`` env i gets goal i mod len(goals) instead (evaluation: every goal
    once). The policy observes (env observation, goal), (num, 2 * obs_dim), or with ``observe_velocity``
    (env observation, the env's velocities, goal), (num, 2 * obs_dim + env.velocity_dim). ``reward`` is
    ``goal_reward`` with the current ``eps`` (and ``reward_distance``); termination is success.
    """

    def __init__(self, env: Env, goals: Any, eps: Tensor, fall_height: float | None = None,
                 fall_penalty: float = 10.0, sequential: bool = False, observe_velocity: bool = False,
                 reward_distance: RewardDistance | None = None, starts: State | None = None,
                 start_share: float = 0.0):
        self.env = env
        if start_share and (starts is None or starts.num < 1):
            raise ValueError("GoalTask: start_share > 0 needs starts, a batch of env states to start from")
        self.starts = starts
        """Env states (a batch) that an episode may start from instead of the reset, with ``start_share``."""
        self.start_share = float(start_share)
        self.layout = goal_layout(env)
        if reward_distance is not None and self.layout.num_bodies != 1:
            raise ValueError(f"GoalTask: a reward distance of points needs one body, {env.name} has "
                             f"{self.layout.num_bodies}")
        self.reward_distance = reward_distance
        """The reward's distance (``goal_reward``); None: the squared straight one."""
        goals = jnp.asarray(np.asarray(goals, np.float32) if not isinstance(goals, jax.Array) else goals,
                            jnp.float32)
        if goals.ndim != 2 or goals.shape[1] != env.obs_dim or goals.shape[0] < 1:
            raise ValueError(f"GoalTask: goals must have shape (num_goals, {env.obs_dim}) for {env.name}, got "
                             f"{tuple(goals.shape)}")
        if not isinstance(eps, Tensor) or eps.ndim != 0:
            raise TypeError("GoalTask: eps must be a 0-d torch tensor (it is annealed in place), got "
                            f"{type(eps).__name__}")
        if fall_height is not None and self.layout.torso_z is None:
            raise ValueError(f"GoalTask: {env.name} has no torso, so it cannot have a fall height")
        self.goals = goals  # (num_goals, obs_dim)
        self.eps = eps
        self.fall_height = fall_height
        self.fall_penalty = float(fall_penalty)
        self.sequential = sequential
        self.velocity_dim = int(env.velocity_dim) if observe_velocity else 0
        """Velocity columns in the policy observation (0 without ``observe_velocity``)."""
        self.obs_dim = 2 * env.obs_dim + self.velocity_dim
        self.action_dim = env.action_dim
        self.action_low = np.asarray(env.action_low, np.float32)
        self.action_high = np.asarray(env.action_high, np.float32)

    @property
    def num_goals(self) -> int:
        return self.goals.shape[0]

    def reset(self, key: jax.Array, num: int) -> GoalState:
        key_env, key_goal = jax.random.split(key)
        if self.sequential:
            index = jnp.arange(num, dtype=jnp.int32) % self.num_goals
        else:
            index = jax.random.randint(key_goal, (num,), 0, self.num_goals, dtype=jnp.int32)
        state = self.env.reset(key_env, num)
        if self.start_share:
            state = self._some_from_starts(state, key_env, num)
        return GoalState(state, self.goals[index], index)

    def _some_from_starts(self, state: State, key: jax.Array, num: int) -> State:
        """``state`` with each row replaced, with probability ``start_share``, by a uniformly drawn start."""
        key_pick, key_which = jax.random.split(jax.random.fold_in(key, 1))
        picked = jax.random.uniform(key_pick, (num,)) < self.start_share
        start = take(self.starts, jax.random.randint(key_which, (num,), 0, self.starts.num))
        return jax.tree_util.tree_map(
            lambda s, r: jnp.where(picked.reshape((num,) + (1,) * (s.ndim - 1)), r.astype(s.dtype), s), state, start)

    def step(self, state: GoalState, action: jax.Array) -> GoalState:
        return dataclasses.replace(state, env=self.env.step(state.env, action))

    def observe(self, state: GoalState) -> jax.Array:
        velocity = [self.env.velocities(state.env.physics)] if self.velocity_dim else []
        return jnp.concatenate([self.env.observe(state.env), *velocity, state.goal], axis=1)

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        reward, terminated, _ = goal_reward(next_obs, self.layout, self.eps, self.fall_height, self.fall_penalty,
                                            self.reward_distance)
        return reward, terminated

    def split_obs(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(env observation (num, obs_dim), goal (num, obs_dim)) of policy observations."""
        d = self.env.obs_dim
        return obs[:, :d], obs[:, -d:]

    def velocity(self, obs: Tensor) -> Tensor:
        """(num, velocity_dim) the velocity columns of policy observations (none without them)."""
        d = self.env.obs_dim
        return obs[:, d:d + self.velocity_dim]

    def relabel(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """A replay minibatch with its terminations recomputed at today's ``eps``: a transition stored while
        eps was looser may no longer be a success (and its target must then bootstrap). The reward does not
        depend on eps, so it stays. Pure tensor work on the 0-d ``eps``: safe inside a captured graph."""
        _, terminated, _ = goal_reward(batch["next_obs"], self.layout, self.eps)
        return {**batch, "terminated": terminated}

    def goal_tie(self) -> tuple[int, ...]:
        """For each policy-observation column, the column whose statistics standardise it
        (``RunningNorm(tie=...)``): every column its own, except the goal's, which take the body positions'
        (the first ``obs_dim`` columns), so that a pose equal to its goal maps to equal normalised halves."""
        d = self.env.obs_dim
        return tuple(range(d + self.velocity_dim)) + tuple(range(d))


def goal_states(env: Env, goals: Any) -> State:
    """The env states of a goal set (``chronogem.dataset.GoalSet``: the goals' physics and observations), as a
    batch to start episodes from (``GoalTask(starts=...)``); a set without the env's physics is an error."""
    names = list(env.reset(jax.random.key(0), 1).physics)
    missing = [k for k in names if k not in goals.physics]
    if missing:
        raise ValueError(f"the goal set holds no {', '.join(missing)} of the {env.name} states: episodes cannot "
                         f"start from its goals")
    physics = {k: jnp.asarray(np.asarray(goals.physics[k])) for k in names}
    return State(physics=physics, obs=jnp.asarray(np.asarray(goals.obs, np.float32)))


def default_fall_height(env_name: str, fall_height: float | None) -> float | None:
    """The fall height to use: ``fall_height`` if given (a non-finite value disables the penalty), else
    the env's (``envs.spec(env_name).min_torso_height``: the paper's humanoid prior, 0.8, gymnasium's failure
    height; none for the others)."""
    if fall_height is None:
        return envs.spec(env_name).min_torso_height
    return fall_height if math.isfinite(fall_height) else None
