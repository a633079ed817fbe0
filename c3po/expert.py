"""Forward-reward experts for zero-shot imitation: gymnasium's v5 forward-progress reward in torch, the
task SAC trains on, and the trained expert policy on disk.

- ``forward_reward(env)``: gymnasium's forward-progress reward of each body, computed in torch from two
  consecutive physics states and the action: ``forward_reward_weight * x_velocity + healthy_reward *
  is_healthy - ctrl_cost_weight * ||ctrl||^2`` (halfcheetah: no healthy term), with ``x_velocity = (x_after
  - x_before) / dt``, x the root's ``qpos[0]`` and ``dt`` the env step's duration (timestep x frame_skip x
  action_repeat). Health is gymnasium's test on the state after the step. ``ctrl`` is the control actually
  applied (the clipped action times the env's ``action_scale``), which is what gymnasium's own env is
  given as its action. Humanoid's x is that of its centre of mass (gymnasium's ``mass_center``), computed
  by forward kinematics from qpos. Difference from gymnasium, because the physics state does not carry
  the contact forces: ant's and humanoid's contact costs (5e-4 and 5e-7 x squared clipped external contact
  forces) are left out.
- ``train_expert``: the shared SAC loop (``chronogem.agents.train``) on ``ForwardTask``, the env seen the
  way gymnasium's policies see it (joint positions without the ground position, joint velocities, and the
  last step's x velocity) with that reward, terminating when unhealthy as gymnasium does.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor

from chronogem import bridge, envs, validate
from chronogem.agents import PolicyNet, SACConfig, policy_file, read_policy, train
from chronogem.envs import Env, GymReward
from chronogem.files import atomic_write

EXPERT_FILE = "expert.pt"
EXPERT_KIND = "expert"
"""The ``kind`` in an expert's meta (``chronogem.agents.POLICY_FORMAT``)."""


# --------------------------------------------------------------------------------------------------------
# Gymnasium's forward reward
# --------------------------------------------------------------------------------------------------------


def gym_reward(env_name: str) -> GymReward:
    """gymnasium v5's reward constants of ``env_name`` (``envs.spec(env_name).gym_reward``; contact costs
    left out: see the module docstring); a ValueError naming the bodies that have one otherwise."""
    found = envs.SPECS[env_name].gym_reward if env_name in envs.SPECS else None
    if found is None:
        raise ValueError(f"no gymnasium forward reward for {env_name!r}; supported: {', '.join(REWARDED)}")
    return found


REWARDED: tuple[str, ...] = tuple(name for name, spec in envs.SPECS.items() if spec.gym_reward is not None)
"""The envs with a gymnasium forward reward (the experts' task)."""

EXPERT_MAY_DIFFER = frozenset({"action_scale"})
"""Env overrides in which an expert's env may differ from the imitating policies' (``c3po imitate``): its
strength. The demonstration's states are the same body's; the imitator pursues them at its own strength."""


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
        self.action_low = bridge.to_host(action_low, torch.float32)
        self.action_high = bridge.to_host(action_high, torch.float32)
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
    spec = gym_reward(env.name)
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


def _legacy(saved: dict) -> tuple[int, int, dict]:
    """An expert.pt of the format before the shared one ("c3po.expert/1"): its obs_dim is the input size."""
    return int(saved["obs_dim"]), int(saved["action_dim"]), {"kind": EXPERT_KIND, **json.loads(saved["meta"])}


def save_expert(path: str, expert: PolicyNet) -> None:
    """Write ``expert`` to the folder ``path`` (``expert.pt``, ``chronogem.agents.POLICY_FORMAT``), atomically."""
    meta = {**expert.meta, "kind": EXPERT_KIND}
    state = policy_file(PolicyNet(expert.actor, expert.obs_norm, expert.normalize_obs, meta))
    atomic_write(os.path.join(path, EXPERT_FILE), lambda tmp: torch.save(state, tmp), ".pt")


def load_expert(path: str, device: torch.device | str | None = None) -> PolicyNet:
    """The expert saved by ``save_expert`` (``path``: its folder or its ``expert.pt``): ForwardTask
    observations (..., obs_dim) -> deterministic actions (..., action_dim)."""
    file = os.path.join(path, EXPERT_FILE) if os.path.isdir(path) else path
    expert = read_policy(file, "expert", EXPERT_KIND, {"c3po.expert/1": _legacy})
    return expert.to(device) if device is not None else expert


def train_expert(env: Env | str, config: ExpertConfig = ExpertConfig(), steps: int | None = None,
                 out: str | None = None, device: torch.device | str | None = None, progress: bool = True,
                 env_overrides: dict[str, Any] | None = None, log_every: int | None = None,
                 on_log: Callable[[dict[str, float], PolicyNet], bool | None] | None = None) -> PolicyNet:
    """Train a forward-reward expert on ``env`` (an env, or a name built with ``env_overrides``) with
    ``chronogem.agents.train`` for ``steps`` transitions (default ``config.total_env_steps``); saved
    to ``out`` if given. Every ``log_every`` transitions (default: a twentieth of the run) ``on_log``, if
    given, gets the log record and the expert as it is then (on the CPU); it returns True to stop early."""
    if isinstance(env, str):
        env = envs.make(env, **(env_overrides or {}))
    task = ForwardTask(env, terminate_when_unhealthy=config.terminate_when_unhealthy)
    total = int(steps if steps is not None else config.total_env_steps)
    meta = {"env": env.name, "env_overrides": envs.identity_overrides(env_overrides), "total_env_steps": total,
            "config": dataclasses.asdict(config)}
    seen: list[dict[str, float]] = []

    def logged(record: dict[str, float], sac: Any) -> bool | None:
        seen.append(record)
        if on_log is None:
            return None
        return on_log(record, PolicyNet.of(sac, meta={**meta, "total_env_steps": int(record["env_steps"]),
                                                      "history": list(seen)}).cpu())

    sac, history = train(task, config.sac, total, config.num_envs, config.episode_length, device=device,
                         progress=progress, log_every=log_every or max(config.num_envs, total // 20), callback=logged)
    meta = {**meta, "total_env_steps": int(history[-1]["env_steps"]) if history else total, "history": history}
    expert = PolicyNet.of(sac, meta=meta).cpu()  # the expert outlives its learner, whatever device that used
    if out is not None:
        save_expert(out, expert)
    return expert
