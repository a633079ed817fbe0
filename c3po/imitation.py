"""Zero-shot imitation (the paper's section "Zero-shot imitation" and its appendix): a C3PO policy asked to
reach, in turn, every n-th state of a demonstration, scored by the environment's own return.

The pieces:

- ``forward_reward(env)``: gymnasium's v5 forward-progress reward of each body, computed in torch from two
  consecutive physics states and the action: ``forward_reward_weight * x_velocity + healthy_reward *
  is_healthy - ctrl_cost_weight * ||ctrl||^2`` (halfcheetah: no healthy term), with ``x_velocity = (x_after
  - x_before) / dt``, x the root's ``qpos[0]`` and ``dt`` the env step's duration (timestep x frame_skip x
  action_repeat). Health is gymnasium's test on the state after the step. ``ctrl`` is the control actually
  applied (the clipped action times the env's ``action_scale``), which is what gymnasium's own env is
  given as its action. Humanoid's x is that of its centre of mass (gymnasium's ``mass_center``), computed
  by forward kinematics from qpos. Difference from gymnasium, because the physics state does not carry
  the contact forces: ant's and humanoid's contact costs (5e-4 and 5e-7 x squared clipped external contact
  forces) are left out.
- ``train_expert``: the shared SAC (``chronogem.agents.train``) on ``ForwardTask``, the env seen the way
  gymnasium's policies see it (joint positions without the ground position, joint velocities, and the last
  step's x velocity) with that reward, terminating when unhealthy as gymnasium does.
- ``expert_trajectory``: one deterministic demonstration of 300 steps.
- ``pursue`` / ``imitate``: the C3PO policy is given target after target. Switching rule: the policy moves on
  to the next target as soon as it is within ``eps`` of the current one (C3PO's success criterion on the
  max-over-bodies squared distance) or after ``budget`` steps on it, whichever comes first; by default
  ``budget = every_n``, so an imitator that never reaches a target keeps to the demonstration's clock, and
  ``eps = None`` (switch on the clock only). After the last target it keeps pursuing the last one. The
  imitation runs as many steps as the demonstration, and its return is the same forward reward summed over
  them (no termination: an unhealthy step just earns no healthy reward).
- ``imitation_table``: expert return against the mean and standard deviation over policies x env seeds of
  the imitation's return, as the paper's table (markdown and JSON).
- ``chronogem_trajectory`` / ``imitate_chronogem``: demonstrations rebuilt from a ChronoGEM dataset's
  ancestry (a final state's lineage replayed from its initial state with its recorded actions), imitated
  the same way, with a video of the imitation and the demonstration as a red ghost (``c3po.render``).

The command ``c3po imitate`` (``add_imitate_parser`` / ``cmd_imitate``) runs all of it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor, nn

from c3po.goals import body_points, goal_distance, goal_layout
from chronogem import bridge, envs, errors, validate
from chronogem.agents import Actor, RunningNorm, SACConfig, train
from chronogem.envs import Env, State
from chronogem.files import atomic_write, load_torch, write_text

GoalConditioned = Callable[[Tensor, Tensor], Tensor]  # (obs (num, d), goal (num, d)) -> (num, action_dim)

EXPERT_FILE = "expert.pt"
EXPERT_FORMAT = "c3po.expert/1"


# --------------------------------------------------------------------------------------------------------
# Gymnasium's forward reward
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GymReward:
    """The constants of one body's gymnasium v5 reward and health test (gymnasium's defaults)."""

    forward_weight: float
    """forward_reward_weight: multiplier of the x velocity."""

    ctrl_cost_weight: float
    """ctrl_cost_weight: multiplier of the squared norm of the applied control."""

    healthy_reward: float = 0.0
    """Reward of every step that ends healthy."""

    healthy_z: tuple[float, float] | None = None
    """Range of the root's height ``qpos[z_index]`` for a healthy state; None: no height test."""

    z_index: int = 1
    """Index of the root's height in qpos."""

    healthy_angle: tuple[float, float] | None = None
    """Range of the torso's angle ``qpos[angle_index]``; None: no angle test."""

    angle_index: int = 2
    """Index of the torso's angle in qpos."""

    healthy_state_range: tuple[float, float] | None = None
    """Range of every entry of ``concat(qpos, qvel)[state_from:]``; None: no such test."""

    state_from: int = 2
    """First entry of the state vector that ``healthy_state_range`` covers."""

    finite_state: bool = False
    """Healthy requires every qpos and qvel entry finite (ant)."""

    inclusive: bool = False
    """Ranges are closed (ant's test) rather than open (hopper's and walker2d's)."""

    excluded_positions: int = 1
    """Leading qpos entries (the ground position) that gymnasium's observation leaves out: 1 for the planar
    bodies (x), 2 for ant and humanoid (x, y)."""

    x_from_com: bool = False
    """The forward term follows the x of the centre of mass (humanoid) instead of the root's ``qpos[0]``."""

    @property
    def has_health(self) -> bool:
        return (self.healthy_z is not None or self.healthy_angle is not None
                or self.healthy_state_range is not None or self.finite_state)


GYM_REWARDS: dict[str, GymReward] = {
    "hopper": GymReward(1.0, 1e-3, healthy_reward=1.0, healthy_z=(0.7, math.inf), healthy_angle=(-0.2, 0.2),
                        healthy_state_range=(-100.0, 100.0)),
    "walker2d": GymReward(1.0, 1e-3, healthy_reward=1.0, healthy_z=(0.8, 2.0), healthy_angle=(-1.0, 1.0)),
    "halfcheetah": GymReward(1.0, 0.1),
    "ant": GymReward(1.0, 0.5, healthy_reward=1.0, healthy_z=(0.2, 1.0), z_index=2, finite_state=True,
                     inclusive=True, excluded_positions=2),
    "humanoid": GymReward(1.25, 0.1, healthy_reward=5.0, healthy_z=(1.0, 2.0), z_index=2, excluded_positions=2,
                          x_from_com=True),
}
"""Gymnasium v5's reward constants per body (contact costs left out: see the module docstring)."""


def _within(x: Tensor, bounds: tuple[float, float], inclusive: bool) -> Tensor:
    lo, hi = bounds
    return (x >= lo) & (x <= hi) if inclusive else (x > lo) & (x < hi)


class ForwardReward:
    """Gymnasium's reward of one body for this library's env step (see the module docstring). Torch tensors
    with any leading batch shape."""

    def __init__(self, name: str, spec: GymReward, dt: float, action_low: np.ndarray, action_high: np.ndarray,
                 action_scale: float, x_of: Callable[[Tensor], Tensor] | None = None):
        if spec.x_from_com and x_of is None:
            raise ValueError(f"{name}: the forward term follows the centre of mass; pass x_of (see forward_reward)")
        self.x_of = x_of if x_of is not None else (lambda qpos: qpos[..., 0])
        """qpos (..., nq) -> the x (...,) whose velocity is rewarded: the root's qpos[0], or the centre of mass."""
        self.name = name
        self.spec = spec
        self.dt = float(dt)
        self.action_low = torch.as_tensor(np.asarray(action_low, np.float32))
        self.action_high = torch.as_tensor(np.asarray(action_high, np.float32))
        self.action_scale = float(action_scale)

    def healthy(self, qpos: Tensor, qvel: Tensor) -> Tensor:
        """(...,) bool gymnasium's health test of states (qpos (..., nq), qvel (..., nv))."""
        s = self.spec
        ok = torch.ones(qpos.shape[:-1], dtype=torch.bool, device=qpos.device)
        if s.healthy_z is not None:
            ok = ok & _within(qpos[..., s.z_index], s.healthy_z, s.inclusive)
        if s.healthy_angle is not None:
            ok = ok & _within(qpos[..., s.angle_index], s.healthy_angle, s.inclusive)
        state = torch.cat([qpos, qvel], -1)
        if s.healthy_state_range is not None:
            ok = ok & _within(state[..., s.state_from:], s.healthy_state_range, s.inclusive).all(-1)
        if s.finite_state:
            ok = ok & torch.isfinite(state).all(-1)
        return ok

    def control(self, action: Tensor) -> Tensor:
        """The control the env applies for ``action``: clipped to the bounds, times ``action_scale``."""
        low, high = self.action_low.to(action.device), self.action_high.to(action.device)
        return torch.clamp(action, low, high) * self.action_scale

    def terms(self, x_velocity: Tensor, next_qpos: Tensor, next_qvel: Tensor, action: Tensor) -> dict[str, Tensor]:
        """The reward of a step that moved the root at ``x_velocity`` (...,) and ended in (next_qpos,
        next_qvel) under ``action`` (..., action_dim): ``reward`` and its terms ``forward``, ``healthy``
        (the healthy reward earned), ``ctrl`` (the cost, subtracted), and ``is_healthy``."""
        s = self.spec
        is_healthy = self.healthy(next_qpos, next_qvel)
        forward = s.forward_weight * x_velocity
        healthy = s.healthy_reward * is_healthy.to(forward.dtype)
        ctrl = s.ctrl_cost_weight * (self.control(action).to(forward.dtype) ** 2).sum(-1)
        return {"reward": forward + healthy - ctrl, "forward": forward, "healthy": healthy, "ctrl": ctrl,
                "is_healthy": is_healthy}

    def __call__(self, qpos: Tensor, next_qpos: Tensor, next_qvel: Tensor, action: Tensor) -> dict[str, Tensor]:
        """``terms`` of the step from ``qpos`` (..., nq) to (``next_qpos``, ``next_qvel``) under ``action``."""
        x_velocity = (self.x_of(next_qpos) - self.x_of(qpos)) / self.dt
        return self.terms(x_velocity, next_qpos, next_qvel, action)


def forward_reward(env: Env | str) -> ForwardReward:
    """Gymnasium's forward reward of a body (an env or a registered name, with this library's defaults) for
    one step of that env."""
    if isinstance(env, str):
        env = envs.make(env)
    if env.name not in GYM_REWARDS:
        raise ValueError(f"no gymnasium forward reward for {env.name!r}; supported: {', '.join(GYM_REWARDS)}")
    spec = GYM_REWARDS[env.name]
    return ForwardReward(env.name, spec, env.control_dt, env.action_low, env.action_high, env.config.action_scale,
                         x_of=com_x(env) if spec.x_from_com else None)


def com_x(env: Env) -> Callable[[Tensor], Tensor]:
    """qpos (..., nq) torch -> (...,) the x of ``env``'s centre of mass (JAX forward kinematics, jitted once,
    through the bridge; float32)."""
    fn = jax.jit(lambda q: env.center_of_mass(q)[:, 0])

    def x_of(qpos: Tensor) -> Tensor:
        flat = qpos.reshape(-1, qpos.shape[-1]).to(torch.float32).contiguous()
        x = bridge.to_torch(fn(bridge.to_jax(flat)))
        return x.to(device=qpos.device, dtype=qpos.dtype).reshape(qpos.shape[:-1])

    return x_of


# --------------------------------------------------------------------------------------------------------
# The expert's task
# --------------------------------------------------------------------------------------------------------


class ForwardTask:
    """A body as a ``chronogem.agents.Task`` for the forward reward. The policy observes gymnasium's view:
    qpos without the ground position, qvel, and the x velocity of the last step (which the reward needs and
    which carries no absolute position), (num, nq - excluded + nv + 1). Terminates when unhealthy if
    ``terminate_when_unhealthy`` (gymnasium's default) and the body has a health test."""

    def __init__(self, env: Env, reward: ForwardReward | None = None, terminate_when_unhealthy: bool = True):
        self.env = env
        self.reward_fn = reward or forward_reward(env)
        self.terminate = terminate_when_unhealthy and self.reward_fn.spec.has_health
        self.skip = self.reward_fn.spec.excluded_positions
        self.nq, self.nv = env.mj_model.nq, env.mj_model.nv
        self.obs_dim = self.nq - self.skip + self.nv + 1
        self.action_dim = env.action_dim
        self.action_low = np.asarray(env.action_low, np.float32)
        self.action_high = np.asarray(env.action_high, np.float32)

    def reset(self, key: jax.Array, num: int) -> dict[str, Any]:
        state = self.env.reset(key, num)
        return {"env": state, "x_velocity": jnp.zeros(num, jnp.float32)}

    def step(self, state: dict[str, Any], action: jax.Array) -> dict[str, Any]:
        nxt = self.env.step(state["env"], action)
        if self.reward_fn.spec.x_from_com:
            dx = self.env.center_of_mass(nxt.physics["qpos"])[:, 0] - self.env.center_of_mass(state["env"].physics["qpos"])[:, 0]
        else:
            dx = nxt.physics["qpos"][:, 0] - state["env"].physics["qpos"][:, 0]
        return {"env": nxt, "x_velocity": dx / self.reward_fn.dt}

    def observe(self, state: dict[str, Any]) -> jax.Array:
        p = state["env"].physics
        return jnp.concatenate([p["qpos"][:, self.skip:], p["qvel"], state["x_velocity"][:, None]], axis=1)

    def split(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(qpos (num, nq) with zeros for the excluded entries, qvel (num, nv), x velocity (num,)) of
        policy observations."""
        k = self.nq - self.skip
        qpos = torch.cat([torch.zeros(*obs.shape[:-1], self.skip, dtype=obs.dtype, device=obs.device),
                          obs[..., :k]], -1)
        return qpos, obs[..., k:k + self.nv], obs[..., -1]

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        qpos, qvel, x_velocity = self.split(next_obs)
        terms = self.reward_fn.terms(x_velocity, qpos, qvel, action)
        terminated = ~terms["is_healthy"] if self.terminate else torch.zeros_like(terms["is_healthy"])
        return terms["reward"], terminated


# --------------------------------------------------------------------------------------------------------
# The expert
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Training of a forward-reward expert with the shared SAC."""

    total_env_steps: int = 1_000_000
    """Transitions to collect in all (all envs together; >= 1)."""

    num_envs: int = 32
    """Parallel envs (>= 1)."""

    episode_length: int = 1000
    """Steps before an episode is cut (gymnasium's time limit; >= 1); it ends earlier when unhealthy."""

    terminate_when_unhealthy: bool = True
    """End an episode when the body is unhealthy (gymnasium's default)."""

    sac: SACConfig = SACConfig(updates_per_step=8.0, learning_starts=10_000)
    """The SAC learner: the usual MuJoCo settings, with 8 updates per vectorised step (a quarter of an
    update per transition at 32 envs)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "total_env_steps", "num_envs", "episode_length")
        validate.boolean(self, "terminate_when_unhealthy")
        validate.instance(self, "sac", SACConfig)


class ExpertPolicy(nn.Module):
    """ForwardTask observations (..., obs_dim) -> deterministic actions (..., action_dim)."""

    def __init__(self, actor: Actor, obs_norm: RunningNorm, normalize_obs: bool, meta: dict[str, Any] | None = None):
        super().__init__()
        self.actor = actor
        self.obs_norm = obs_norm
        self.normalize_obs = normalize_obs
        self.meta = dict(meta or {})
        """env, env_overrides, total_env_steps, history."""

    @torch.no_grad()
    def forward(self, obs: Tensor) -> Tensor:
        x = obs.to(device=self.actor.low.device, dtype=torch.float32)
        z = self.obs_norm(x) if self.normalize_obs else x
        return self.actor.deterministic(z).to(obs.device)


def save_expert(path: str, expert: ExpertPolicy) -> None:
    """Write ``expert`` to the folder ``path`` (``expert.pt``), atomically."""
    a = expert.actor
    state = {
        "format": EXPERT_FORMAT, "obs_dim": a.net[0].in_features, "action_dim": a.action_dim,
        "hidden": [m.out_features for m in a.net if isinstance(m, nn.Linear)][:-1],
        "action_low": a.low.cpu(), "action_high": a.high.cpu(), "actor": a.state_dict(),
        "obs_norm": expert.obs_norm.state_dict(), "obs_clip": expert.obs_norm.clip,
        "normalize_obs": expert.normalize_obs, "meta": json.dumps(expert.meta, default=str),
    }
    atomic_write(os.path.join(path, EXPERT_FILE), lambda tmp: torch.save(state, tmp), ".pt")


def load_expert(path: str, device: torch.device | str | None = None) -> ExpertPolicy:
    """The expert saved by ``save_expert`` (``path``: its folder or its ``expert.pt``)."""
    file = os.path.join(path, EXPERT_FILE) if os.path.isdir(path) else path
    saved = load_torch(file, EXPERT_FORMAT, "expert")
    actor = Actor(int(saved["obs_dim"]), int(saved["action_dim"]), tuple(saved["hidden"]), saved["action_low"],
                  saved["action_high"])
    actor.load_state_dict(saved["actor"])
    norm = RunningNorm(int(saved["obs_dim"]), saved["obs_clip"])
    norm.load_state_dict(saved["obs_norm"])
    expert = ExpertPolicy(actor, norm, bool(saved["normalize_obs"]), json.loads(saved["meta"])).eval()
    return expert.to(device) if device is not None else expert


def train_expert(env: Env | str, config: ExpertConfig = ExpertConfig(), steps: int | None = None,
                 out: str | None = None, device: torch.device | str | None = None, progress: bool = True,
                 env_overrides: dict[str, Any] | None = None) -> ExpertPolicy:
    """Train a forward-reward expert on ``env`` (an env, or a name built with ``env_overrides``) with
    ``chronogem.agents.train`` for ``steps`` transitions (default ``config.total_env_steps``); saved
    to ``out`` if given."""
    if isinstance(env, str):
        env = envs.make(env, **(env_overrides or {}))
    task = ForwardTask(env, terminate_when_unhealthy=config.terminate_when_unhealthy)
    total = int(steps if steps is not None else config.total_env_steps)
    sac, history = train(task, config.sac, total, config.num_envs, config.episode_length, device=device,
                         progress=progress, log_every=max(config.num_envs, total // 20))
    meta = {"env": env.name, "env_overrides": env_overrides or {}, "total_env_steps": total,
            "config": dataclasses.asdict(config), "history": history}
    expert = ExpertPolicy(copy_module(sac.actor), copy_module(sac.obs_norm), config.sac.normalize_obs, meta).eval()
    if out is not None:
        save_expert(out, expert)
    return expert


def copy_module(module: nn.Module) -> nn.Module:
    """A CPU copy of a module (the expert outlives its learner, whatever device that used)."""
    import copy

    return copy.deepcopy(module).cpu()


# --------------------------------------------------------------------------------------------------------
# Trajectories and rollouts
# --------------------------------------------------------------------------------------------------------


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
    return forward_reward(env) if env.name in GYM_REWARDS else None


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
    state = starts(env, [seed])
    qpos, qvel = _positions(state)
    velocity = torch.zeros(1, device=qpos.device)
    states, actions = [state], []
    for _ in range(steps):
        # ForwardTask.observe, in torch: its jitted step would compile the body once more per task object.
        obs = torch.cat([qpos[:, task.skip:], qvel, velocity[:, None]], -1)
        action = expert(obs).to(torch.float32)
        state = _step(env, state, bridge.to_jax(action.contiguous()))
        next_qpos, qvel = _positions(state)
        velocity = (next_qpos[:, 0] - qpos[:, 0]) / task.reward_fn.dt
        qpos = next_qpos
        states.append(state), actions.append(action)
    return _trajectory(env, states, actions)


def replay_actions(env: Env, start: State, actions: np.ndarray) -> Trajectory:
    """The trajectory of ``actions`` (T, action_dim) from the single state ``start`` (num = 1), with the
    env's forward reward if it has one."""
    states, acts = [start], []
    for a in torch.as_tensor(np.asarray(actions, np.float32)):
        acts.append(a[None].contiguous())
        states.append(_step(env, states[-1], bridge.to_jax(acts[-1])))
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
    goals = torch.as_tensor(np.asarray(targets, np.float32), device=obs.device)
    if goals.ndim != 2 or goals.shape[1] != env.obs_dim or len(goals) == 0:
        raise ValueError(f"pursue: targets must be (K, {env.obs_dim}), got {tuple(goals.shape)}")
    reward = _reward_of(env)
    num, last = obs.shape[0], len(goals) - 1
    k = torch.zeros(num, dtype=torch.int64, device=obs.device)
    on_target = torch.zeros_like(k)
    threshold = torch.tensor(-math.inf if eps is None else float(eps), device=obs.device)
    q, _ = _positions(state)
    rec: dict[str, list[Tensor]] = {n: [] for n in ("obs", "qpos", "action", "reward", "target", "distance", "reached")}
    rec["obs"].append(obs), rec["qpos"].append(q)
    for _ in range(steps):
        goal = goals[k]
        action = policy(obs, goal).to(device=obs.device, dtype=torch.float32)
        nxt = _step(env, state, bridge.to_jax(action.contiguous()))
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
        state, obs, q = nxt, next_obs, nq
    out = {n: torch.stack(v).cpu().numpy() for n, v in rec.items() if v}
    return Pursuit(out["obs"], out["qpos"], out["action"], out.get("reward"), out["target"], out["distance"],
                   out["reached"], len(goals))


def target_steps(length: int, every_n: int) -> np.ndarray:
    """The demonstration's time steps used as targets: every_n, 2 every_n, ... up to ``length``."""
    if every_n < 1 or every_n > length:
        raise ValueError(f"every_n must be in [1, {length}], got {every_n}")
    return np.arange(every_n, length + 1, every_n)


@dataclasses.dataclass
class Imitation:
    """``imitate``'s result."""

    pursuit: Pursuit
    target_steps: np.ndarray  # (K,) the demonstration's time step of each target
    returns: np.ndarray  # (num,) the imitation's return per env seed
    seeds: tuple[int, ...]


def imitate(policy: GoalConditioned, env: Env, trajectory: Trajectory, every_n: int, eps: float | None = None,
            budget: int | None = None, seeds: Sequence[int] = (0,), steps: int | None = None) -> Imitation:
    """Zero-shot imitation: ``policy`` pursues every ``every_n``-th state of ``trajectory`` in turn (the
    switching rule of ``pursue``, ``budget`` default ``every_n``) for ``steps`` steps (default the
    trajectory's length), from the start of each env seed; returns the env's return of each."""
    at = target_steps(len(trajectory), every_n)
    run = pursue(policy, env, trajectory.obs[at], steps or len(trajectory), budget or every_n, eps, seeds=seeds)
    return Imitation(run, at, run.returns, tuple(int(s) for s in seeds))


def imitation_table(env: Env, policies: Sequence[tuple[str, GoalConditioned]], trajectory: Trajectory,
                    every_n: int, seeds: Sequence[int] = (0, 1, 2), eps: float | None = None,
                    budget: int | None = None) -> dict[str, Any]:
    """The paper's table row for one body: the demonstration's return, and the mean and standard deviation
    (over every policy x env seed, population std) of the imitation's return; ``runs`` lists each."""
    runs = []
    for label, policy in policies:
        result = imitate(policy, env, trajectory, every_n, eps, budget, seeds)
        for seed, ret in zip(result.seeds, result.returns):
            runs.append({"policy": label, "seed": seed, "return": float(ret)})
    returns = np.asarray([r["return"] for r in runs])
    return {"env": env.name, "expert_return": trajectory.ret, "imitation_mean": float(returns.mean()),
            "imitation_std": float(returns.std()), "ratio": float(returns.mean() / trajectory.ret)
            if trajectory.ret else math.nan, "every_n": every_n, "steps": len(trajectory),
            "eps": eps, "budget": budget or every_n, "runs": runs}


def table_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """Rows of ``imitation_table`` as the paper's markdown table."""
    lines = ["| Environment | Expert | Zero-shot imitation | Imitation / expert | Runs |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['env']} | {r['expert_return']:.2f} | {r['imitation_mean']:.2f} ± "
                     f"{r['imitation_std']:.2f} | {r['ratio']:.2f} | {len(r['runs'])} |")
    return "\n".join(lines) + "\n"


def write_table(out: str, rows: Sequence[dict[str, Any]], extra: dict[str, Any] | None = None) -> None:
    """``imitation.json`` and ``imitation.md`` in the folder ``out``, atomically."""
    write_text(os.path.join(out, "imitation.json"), json.dumps({"rows": list(rows), **(extra or {})}, indent=2,
                                                                 default=str))
    write_text(os.path.join(out, "imitation.md"), table_markdown(rows))


# --------------------------------------------------------------------------------------------------------
# ChronoGEM demonstrations
# --------------------------------------------------------------------------------------------------------


def chronogem_demo(env: Env, goals: Any, index: int) -> tuple[State, Trajectory, float]:
    """The trajectory that led ChronoGEM to final state ``index`` of a dataset (a ``GoalSet`` loaded with
    ``with_ancestry=True``): its lineage's initial state (full physics, solver warm start included) replayed
    with its recorded actions, as in ``chronogem.explorer.replay``. Returns the initial state (a batch of
    one), the trajectory, and the replay's error: C3PO's distance between its last state and the stored
    goal (zero up to floating-point differences between devices)."""
    from chronogem.explorer import Ancestry

    anc = goals.ancestry
    if anc is None:
        raise ValueError("chronogem_demo: the dataset has no ancestry (load it with with_ancestry=True; it must "
                         "have been saved with it)")
    if not 0 <= index < len(goals):
        raise IndexError(f"chronogem_demo: index {index} outside the dataset's {len(goals)} states")
    initial = State(physics={k: jnp.asarray(np.asarray(v)) for k, v in anc["initial"].items()},
                    obs=jnp.asarray(np.asarray(anc["initial_obs"])))
    ancestry = Ancestry(initial, [np.asarray(p) for p in anc["parents"]], [np.asarray(a) for a in anc["actions"]])
    first = int(ancestry.lineage(index)[0])
    start = jax.tree_util.tree_map(lambda x: x[first:first + 1], initial)
    trajectory = replay_actions(env, start, ancestry.trajectory_actions(index))
    layout = goal_layout(env)
    last = torch.as_tensor(trajectory.obs[-1:])
    stored = torch.as_tensor(np.asarray(goals.obs[index:index + 1], np.float32))
    return start, trajectory, float(goal_distance(body_points(layout, last), body_points(layout, stored))[0])


def imitate_chronogem(policy: GoalConditioned, env: Env, goals: Any, indices: Sequence[int], every_n: int,
                      eps: float | None = None, budget: int | None = None, out: str | None = None,
                      video: bool = True) -> list[dict[str, Any]]:
    """Imitation of ChronoGEM demonstrations: for each dataset index, its rebuilt trajectory imitated from
    the demonstration's own initial state. Per index: the replay error, the mean over targets of the
    smallest distance reached to each, the final distance to the demonstration's last state, and (with
    ``out`` and ``video``, for a body) a video of the imitation with the demonstration at the same time as
    the red ghost."""
    layout = goal_layout(env)
    rows = []
    for i in indices:
        start, demo, replay_error = chronogem_demo(env, goals, int(i))
        at = target_steps(len(demo), every_n)
        run = pursue(policy, env, demo.obs[at], len(demo), budget or every_n, eps, start=start)
        final = goal_distance(body_points(layout, torch.as_tensor(run.obs[-1])),
                              body_points(layout, torch.as_tensor(demo.obs[-1:])))
        row = {"index": int(i), "replay_error": replay_error, "steps": len(demo), "every_n": every_n,
               "mean_target_distance": float(np.mean(run.target_min_distance())),
               "final_distance": float(final[0])}
        if out is not None and video and env.name != "maze":
            from c3po.render import render_video

            row["video"] = render_video(env, run.qpos[:, 0], os.path.join(out, f"chronogem_{int(i)}.mp4"),
                                        ghost_qpos=demo.qpos)
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------------------
# Command line: `c3po imitate`
# --------------------------------------------------------------------------------------------------------


def add_imitate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``imitate`` to a ``c3po`` sub-command parser set (``argparse``'s ``add_subparsers()``)."""
    p = subparsers.add_parser(
        "imitate", help="zero-shot imitation of a forward-reward expert (and of ChronoGEM trajectories)",
        description="The C3PO policy pursues every N-th state of an expert's demonstration in turn; writes the "
                    "paper's table (imitation.md, imitation.json), the demonstration, and videos.")
    p.add_argument("--env", required=True, help=f"body, one of: {', '.join(GYM_REWARDS)}")
    p.add_argument("--policy", required=True, action="append", metavar="DIR",
                   help="C3PO run folder or policy.pt; repeat for several policies (the paper: 3 ChronoGEM seeds)")
    expert = p.add_mutually_exclusive_group(required=True)
    expert.add_argument("--expert", metavar="DIR", help="folder holding expert.pt (e.g. OUT/expert of an earlier run)")
    expert.add_argument("--train-expert-steps", type=int, metavar="N",
                        help="train the expert with SAC for N transitions first (saved under OUT/expert)")
    p.add_argument("--expert-num-envs", type=int, default=ExpertConfig.num_envs,
                   help=f"parallel envs of the expert's SAC (default: {ExpertConfig.num_envs})")
    p.add_argument("--every", type=int, default=10, metavar="N",
                   help="target every N-th demonstrated state (default: 10)")
    p.add_argument("--seeds", type=int, default=3, help="env seeds per policy (default: 3)")
    p.add_argument("--steps", type=int, default=300,
                   help="length of the demonstration and of the imitation (default: 300)")
    p.add_argument("--eps", type=float, default=None,
                   help="move to the next target once within this squared distance (default: on the clock only)")
    p.add_argument("--budget", type=int, default=None, help="steps per target at most (default: --every)")
    p.add_argument("--goals", default=None, metavar="FILE",
                   help="a ChronoGEM goal dataset saved with its ancestry: also imitate its trajectories")
    p.add_argument("--trajectories", type=int, default=4, help="ChronoGEM trajectories to imitate (default: 4)")
    p.add_argument("--goal-every", type=int, default=4, help="target every N-th state of those (default: 4)")
    p.add_argument("--no-video", action="store_true", help="no videos")
    p.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while the expert trains")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=cmd_imitate)
    return p


def _error(message: str) -> int:
    print(f"error: {errors.one_line(message)}", file=sys.stderr)
    return 2


def save_trajectory(path: str, trajectory: Trajectory) -> None:
    """A Trajectory as an .npz of its arrays, atomically."""
    atomic_write(path, lambda tmp: np.savez(tmp, **dataclasses.asdict(trajectory)), ".npz")


def cmd_imitate(args: argparse.Namespace) -> int:
    """`c3po imitate`: see ``add_imitate_parser``. Returns the exit status."""
    from c3po.policy import load_policy

    if args.env not in GYM_REWARDS:
        return _error(f"no forward reward for env {args.env!r}; supported: {', '.join(GYM_REWARDS)}")
    if args.every < 1 or args.every > args.steps or args.seeds < 1:
        return _error(f"--every must be in [1, --steps={args.steps}] and --seeds >= 1")
    # Everything about the inputs before anything is trained or compiled (a ValueError: `error:` and exit 2).
    device = bridge.learner_device(args.device)
    config = None if args.expert is not None else ExpertConfig(total_env_steps=args.train_expert_steps,
                                                               num_envs=args.expert_num_envs)
    goals = None
    if args.goals is not None:
        from chronogem.dataset import load_goals

        goals = load_goals(args.goals, env=args.env, with_ancestry=True)
        if goals.ancestry is None:
            return _error(f"{args.goals}: saved without its ancestry, so its trajectories cannot be rebuilt")
    policies, overrides = [], None
    for path in args.policy:
        try:
            policy = load_policy(path, device)
        except (FileNotFoundError, ValueError) as err:
            if errors.debugging(args):  # --debug: the traceback instead of the line
                raise
            return _error(str(err))
        if policy.meta.get("env") != args.env:
            return _error(f"{path}: this policy is for env {policy.meta.get('env')!r}, not {args.env!r}")
        mine = dict(policy.meta.get("env_overrides") or {})
        if overrides is not None and mine != overrides:
            return _error(f"{path}: env overrides {mine} differ from the first policy's {overrides}")
        overrides = mine
        policies.append((path, policy))
    env = envs.make(args.env, **(overrides or {}))

    if args.expert is not None:
        try:
            expert = load_expert(args.expert, device)
        except (FileNotFoundError, ValueError) as err:
            if errors.debugging(args):  # --debug: the traceback instead of the line
                raise
            return _error(str(err))
        if expert.meta.get("env") != args.env or dict(expert.meta.get("env_overrides") or {}) != (overrides or {}):
            return _error(f"{args.expert}: the expert is for {expert.meta.get('env')!r} with overrides "
                          f"{expert.meta.get('env_overrides')}, the policies for {args.env!r} with {overrides}")
    errors.inputs_checked(args)
    if config is not None:
        expert = train_expert(env, config, out=os.path.join(args.out, "expert"), device=device,
                              progress=not args.no_progress, env_overrides=overrides).to(device)
    demo = expert_trajectory(expert, env, args.steps, seed=0)
    save_trajectory(os.path.join(args.out, "expert_trajectory.npz"), demo)
    seeds = tuple(range(args.seeds))
    row = imitation_table(env, policies, demo, args.every, seeds, args.eps, args.budget)
    extra = {"device": str(jax.devices()[0].device_kind), "expert_env_steps": expert.meta.get("total_env_steps"),
             "policy_env_steps": {label: p.meta.get("env_steps") for label, p in policies},
             "env_overrides": overrides, "expert_seed": 0, "seeds": list(seeds)}

    if goals is not None:
        indices = np.unique(np.linspace(0, len(goals) - 1, max(1, args.trajectories)).round().astype(int))
        try:
            extra["chronogem"] = imitate_chronogem(policies[0][1], env, goals, indices.tolist(), args.goal_every,
                                                   args.eps, None, out=args.out, video=not args.no_video)
        except RuntimeError as err:  # no OpenGL backend: imitate without the videos
            print(f"warning: {err}; ChronoGEM imitation without videos", file=sys.stderr)
            extra["chronogem"] = imitate_chronogem(policies[0][1], env, goals, indices.tolist(), args.goal_every,
                                                   args.eps, None, out=args.out, video=False)
    if not args.no_video:
        try:
            extra["videos"] = _demo_videos(env, policies[0][1], demo, args, seeds[0])
        except RuntimeError as err:
            print(f"warning: no videos: {err}", file=sys.stderr)
    write_table(args.out, [row], extra)
    print(table_markdown([row]), end="")
    print(f"wrote {args.out}")
    return 0


def _demo_videos(env: Env, policy: GoalConditioned, demo: Trajectory, args: argparse.Namespace,
                 seed: int) -> dict[str, str]:
    """The demonstration alone, and the imitation of env seed ``seed`` with the demonstration as the ghost."""
    from c3po.render import render_video

    run = imitate(policy, env, demo, args.every, args.eps, args.budget, seeds=(seed,))
    return {"expert": render_video(env, demo.qpos, os.path.join(args.out, "expert.mp4")),
            "imitation": render_video(env, run.pursuit.qpos[:, 0], os.path.join(args.out, "imitation.mp4"),
                                      ghost_qpos=demo.qpos)}
