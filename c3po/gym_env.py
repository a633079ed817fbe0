"""ChronoGEM's goal sets as gymnasium goal environments, for any goal-conditioned learner (Stable-Baselines3's
SAC with ``HerReplayBuffer``, a CleanRL script, one's own).

``GoalEnv`` is one env (a body on either engine, or the maze) pursuing goals drawn from a goal file, with
C3PO's task: the observation is a dict of ``observation`` (the env's observation, and its velocities with
``observe_velocity``), ``achieved_goal`` (the body positions, C3PO's goal space) and ``desired_goal``;
the reward is C3PO's, minus the largest squared distance of a body to its goal position (and
``fall_penalty`` where the torso is below ``fall_height``), vectorised in ``compute_reward`` as gymnasium's
goal environments have it; an episode terminates on success (that distance below ``eps``) and is
truncated after ``episode_length`` steps. ``GoalVectorEnv`` steps ``num_envs`` of them in one batched call of
the env (gymnasium's next-step autoreset). Registered with gymnasium under ``chronogem/ENV-goal-v0``
(``gymnasium.make("chronogem/hopper-goal-v0", goals="goals.npz")``).

Goals come from the goal file's training or evaluation split (``split``), the same split as ``c3po train``
makes with the same sizes and seed, so a policy trained by C3PO is evaluated here on its own held-out goals.
A C3PO policy acts in it through ``GoalPolicy.predict``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import jax
import numpy as np
import torch
from gymnasium import spaces

from c3po.goals import goal_distance, goal_layout
from c3po.train import goal_split
from c3po.config import c3po_config
from chronogem import envs
from chronogem.dataset import GoalSet

SPLITS = ("train", "eval")


def _goals(env: str, goals: str | GoalSet, split: str, num_train_goals: int, num_eval_goals: int, seed: int,
           env_overrides: dict[str, Any] | None) -> tuple[np.ndarray, dict[str, Any]]:
    """(G, obs_dim) the goals of ``split`` and the env overrides to build the env with (``goal_split``)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    config = c3po_config(num_train_goals=num_train_goals, num_eval_goals=num_eval_goals, seed=seed)
    train, held_out, overrides = goal_split(env, goals, config, env_overrides)
    chosen = train if split == "train" else held_out
    return chosen.obs.to(torch.float32).numpy(), overrides


class _Task:
    """What the single and the vectorised goal envs share: the env, the goals, the reward and its spaces."""

    def __init__(self, env: str, goals: str | GoalSet, *, eps: float, episode_length: int, split: str,
                 num_train_goals: int, num_eval_goals: int, seed: int, observe_velocity: bool,
                 fall_height: float | None, fall_penalty: float, env_overrides: dict[str, Any] | None):
        if not (math.isfinite(eps) and eps > 0) or episode_length < 1 or fall_penalty < 0:
            raise ValueError(f"GoalEnv: need eps > 0 (finite), episode_length >= 1 and fall_penalty >= 0, got "
                             f"{eps}, {episode_length}, {fall_penalty}")
        self.goals, overrides = _goals(env, goals, split, num_train_goals, num_eval_goals, seed, env_overrides)
        self.env = envs.make(env, **overrides)
        self.layout = goal_layout(self.env)
        self.eps, self.episode_length = float(eps), int(episode_length)
        self.observe_velocity = bool(observe_velocity) and self.env.velocity_dim > 0
        self.fall_height = envs.spec(env).min_torso_height if fall_height is None else fall_height
        if self.fall_height is not None and (not math.isfinite(self.fall_height) or self.layout.torso_z is None):
            self.fall_height = None
        self.fall_penalty = float(fall_penalty)
        d = self.env.obs_dim
        width = d + (self.env.velocity_dim if self.observe_velocity else 0)
        box = lambda n: spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
        self.observation_space = spaces.Dict({"observation": box(width), "achieved_goal": box(d),
                                              "desired_goal": box(d)})
        self.action_space = spaces.Box(self.env.action_low, self.env.action_high, dtype=np.float32)
        self._reset = jax.jit(self.env.reset, static_argnums=1)
        self._step = jax.jit(self.env.step)

    def observe(self, state: Any, goal: np.ndarray) -> dict[str, np.ndarray]:
        """The dict observation of a batch of states (num, ...) pursuing ``goal`` (num, obs_dim)."""
        obs = np.asarray(state.obs, np.float32)
        parts = [obs] + ([np.asarray(self.env.velocities(state.physics), np.float32)] if self.observe_velocity else [])
        return {"observation": np.concatenate(parts, -1), "achieved_goal": obs, "desired_goal": goal.astype(np.float32)}

    def distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """(...,) C3PO's distance: the largest squared distance of a body to its goal position."""
        points = lambda x: torch.as_tensor(x, dtype=torch.float64).reshape(*x.shape[:-1], self.layout.num_bodies,  # noqa: E731
                                                                            self.layout.coord)
        return goal_distance(points(np.asarray(achieved)), points(np.asarray(desired))).numpy()

    def reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """(...,) C3PO's reward of arriving at ``achieved`` with goal ``desired`` (both (..., obs_dim))."""
        reward = -self.distance(achieved, desired)
        if self.fall_height is not None:
            reward = reward - self.fall_penalty * (np.asarray(achieved)[..., self.layout.torso_z] < self.fall_height)
        return reward.astype(np.float32)


class GoalEnv(gymnasium.Env):
    """One goal-reaching episode at a time (see the module docstring). ``reset(seed=...)`` seeds both the
    goal draws and the env's reset distribution; ``options={"goal_index": i}`` pursues goal i of the split,
    ``options={"state": s}`` starts from a given batch-of-one ``State`` instead of a reset."""

    metadata = {"render_modes": []}

    def __init__(self, env: str, goals: str | GoalSet, eps: float = 0.25, episode_length: int = 128,
                 split: str = "train", num_train_goals: int = 4096, num_eval_goals: int = 128, seed: int = 0,
                 observe_velocity: bool = False, fall_height: float | None = None, fall_penalty: float = 10.0,
                 env_overrides: dict[str, Any] | None = None):
        self.task = _Task(env, goals, eps=eps, episode_length=episode_length, split=split,
                          num_train_goals=num_train_goals, num_eval_goals=num_eval_goals, seed=seed,
                          observe_velocity=observe_velocity, fall_height=fall_height, fall_penalty=fall_penalty,
                          env_overrides=env_overrides)
        self.observation_space, self.action_space = self.task.observation_space, self.task.action_space
        self._state: Any = None
        self._goal = self.task.goals[:1]
        self._steps = 0

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """C3PO's reward, vectorised over any leading shape (what HER relabels with)."""
        return self.task.reward(achieved_goal, desired_goal)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        index = options.get("goal_index")
        index = int(self.np_random.integers(len(self.task.goals))) if index is None else int(index)
        self._goal = self.task.goals[index][None]
        if options.get("state") is not None:
            self._state = options["state"]
        else:
            key = jax.random.key(int(self.np_random.integers(2**31)))
            self._state = self.task._reset(key, 1)
        self._steps = 0
        obs = self.task.observe(self._state, self._goal)
        return {k: v[0] for k, v in obs.items()}, {"goal_index": index}

    def step(self, action: np.ndarray):
        action = np.asarray(action, np.float32).reshape(1, -1)
        self._state = self.task._step(self._state, action)
        self._steps += 1
        obs = self.task.observe(self._state, self._goal)
        distance = float(self.task.distance(obs["achieved_goal"], obs["desired_goal"])[0])
        reward = float(self.task.reward(obs["achieved_goal"], obs["desired_goal"])[0])
        success = distance < self.task.eps
        info = {"is_success": success, "distance": distance}
        return {k: v[0] for k, v in obs.items()}, reward, success, self._steps >= self.task.episode_length, info


class GoalVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` goal envs stepped in one batched call of the env (MJX or MuJoCo C threads the batch),
    with gymnasium's next-step autoreset: the step after an episode's end resets that env (its reward 0)."""

    metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, env: str, goals: str | GoalSet, num_envs: int, **kwargs: Any):
        if num_envs < 1:
            raise ValueError(f"GoalVectorEnv: num_envs must be >= 1, got {num_envs}")
        self.task = _Task(env, goals, **{**_DEFAULTS, **kwargs})
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = self.task.observation_space, self.task.action_space
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._rng = np.random.default_rng()
        self._state: Any = None
        self._goal = np.zeros((num_envs, self.task.env.obs_dim), np.float32)
        self._steps = np.zeros(num_envs, np.int64)
        self._ended = np.zeros(num_envs, bool)

    def _fresh(self) -> tuple[Any, np.ndarray]:
        key = jax.random.key(int(self._rng.integers(2**31)))
        return self.task._reset(key, self.num_envs), self.task.goals[self._rng.integers(len(self.task.goals), size=self.num_envs)]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state, self._goal = self._fresh()
        self._steps[:] = 0
        self._ended[:] = False
        return self.task.observe(self._state, self._goal), {}

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions, np.float32).reshape(self.num_envs, -1)
        nxt = self.task._step(self._state, actions)
        if self._ended.any():  # next-step autoreset: the envs that ended last step start afresh instead
            fresh, goals = self._fresh()
            keep = jax.numpy.asarray(self._ended)
            nxt = jax.tree_util.tree_map(lambda f, x: jax.numpy.where(keep.reshape((-1,) + (1,) * (x.ndim - 1)), f, x),
                                         fresh, nxt)
            self._goal = np.where(self._ended[:, None], goals, self._goal)
            self._steps[self._ended] = 0
        self._state = nxt
        self._steps += 1
        self._steps[self._ended] = 0
        obs = self.task.observe(self._state, self._goal)
        distance = self.task.distance(obs["achieved_goal"], obs["desired_goal"])
        reward = np.where(self._ended, 0.0, self.task.reward(obs["achieved_goal"], obs["desired_goal"])).astype(np.float32)
        terminated = (distance < self.task.eps) & ~self._ended
        truncated = (self._steps >= self.task.episode_length) & ~self._ended
        restarted = self._ended.copy()
        self._ended = terminated | truncated
        return obs, reward, terminated, truncated, {"is_success": terminated, "distance": distance,
                                                    "restarted": restarted}

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        return self.task.reward(achieved_goal, desired_goal)


_DEFAULTS = dict(eps=0.25, episode_length=128, split="train", num_train_goals=4096, num_eval_goals=128, seed=0,
                 observe_velocity=False, fall_height=None, fall_penalty=10.0, env_overrides=None)


def env_id(env: str) -> str:
    """The gymnasium id of ``env``'s goal environment."""
    return f"chronogem/{env}-goal-v0"


def register() -> None:
    """Register every env's goal environment with gymnasium (idempotent): ``gymnasium.make(env_id(name),
    goals=PATH, ...)`` and ``gymnasium.make_vec(env_id(name), num_envs, goals=PATH, ...)``."""
    for name in envs.NAMES:
        if env_id(name) not in gymnasium.registry:
            gymnasium.register(id=env_id(name), entry_point=GoalEnv, kwargs={"env": name},
                               vector_entry_point=GoalVectorEnv, disable_env_checker=False)


register()

__all__ = ["GoalEnv", "GoalVectorEnv", "SPLITS", "env_id", "register"]
