"""A trained C3PO policy as a plain torch module: ``c3po.load_policy(DIR)(obs, goal) -> action`` (and
``(obs, goal, velocity)`` for a policy trained with ``observe_velocity``).

Needs only ``policy.pt`` (written with every checkpoint, in the one policy format of
``chronogem.agents.POLICY_FORMAT``, of kind "goal"): the actor, the observation normaliser and the shapes;
neither the trainer, the critics nor the replay buffer. Actions are deterministic (the squashed
mean of the policy) and lie inside the env's action bounds.
"""

from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor, nn

from c3po.checkpoint import CHECKPOINT
from chronogem.agents import PolicyNet, policy_header, read_policy

POLICY_FILE = "policy.pt"
POLICY_KIND = "goal"
"""The ``kind`` in a C3PO policy's meta (``chronogem.agents.POLICY_FORMAT``); its meta also holds env,
env_overrides, obs_dim, velocity_dim, eps and env_steps."""


def _legacy(saved: dict) -> tuple[int, int, dict]:
    """A policy.pt of the format before the shared one ("c3po.policy/1"): its meta at the top level."""
    obs_dim, velocity_dim = int(saved["obs_dim"]), int(saved.get("velocity_dim", 0))
    meta = {"kind": POLICY_KIND, **{k: saved[k] for k in ("env", "env_overrides", "eps", "env_steps")},
            "obs_dim": obs_dim, "velocity_dim": velocity_dim}
    return 2 * obs_dim + velocity_dim, int(saved["action_dim"]), meta


LEGACY = {"c3po.policy/1": _legacy}


class GoalPolicy(nn.Module):
    """obs (..., obs_dim) and goal (..., obs_dim) -> action (..., action_dim), deterministic.

    Shapes are checked (a clear error), and so are values: an obs, goal or velocity holding NaN or inf is
    refused by name, which reads one flag back from the device. Rollouts that feed the policy from a
    collector (finite by construction: diverged envs are reset) pass ``check_finite=False`` and skip that
    host synchronisation; then NaN in a row gives NaN for that row's action only. What acts is a
    ``chronogem.agents.PolicyNet`` over [obs, velocity, goal]."""

    def __init__(self, net: PolicyNet, obs_dim: int, velocity_dim: int = 0):
        super().__init__()
        if net.in_dim != 2 * obs_dim + velocity_dim:
            raise ValueError(f"GoalPolicy: a policy of {net.in_dim} inputs cannot take obs and goal of {obs_dim} "
                             f"and {velocity_dim} velocities")
        self.net = net
        self.obs_dim = obs_dim
        self.velocity_dim = velocity_dim
        """Velocity columns the policy observes between obs and goal (``C3POConfig.observe_velocity``)."""
        self.action_dim = net.action_dim
        self.meta = net.meta
        """Where the policy comes from: its kind, env, env_overrides, obs_dim, velocity_dim, eps reached,
        env_steps."""

    @property
    def actor(self) -> Any:
        return self.net.actor

    @property
    def obs_norm(self) -> Any:
        return self.net.obs_norm

    @torch.no_grad()
    def forward(self, obs: Tensor, goal: Tensor, velocity: Tensor | None = None, *,
                check_finite: bool = True) -> Tensor:
        obs, goal = torch.as_tensor(obs), torch.as_tensor(goal)
        if obs.shape[-1:] != (self.obs_dim,) or goal.shape != obs.shape:
            raise ValueError(f"C3PO policy for {self.meta.get('env', '?')}: obs and goal must both have shape "
                             f"(..., {self.obs_dim}), got {tuple(obs.shape)} and {tuple(goal.shape)}")
        parts = [obs]
        if self.velocity_dim:
            if velocity is None or tuple(torch.as_tensor(velocity).shape) != (*obs.shape[:-1], self.velocity_dim):
                raise ValueError(f"C3PO policy for {self.meta.get('env', '?')}: it observes the env's velocities; "
                                 f"pass velocity of shape (..., {self.velocity_dim}) (Env.velocities), got "
                                 f"{None if velocity is None else tuple(torch.as_tensor(velocity).shape)}")
            parts.append(torch.as_tensor(velocity).to(obs.device))
        device = self.actor.low.device
        x = torch.cat([*parts, goal], -1).to(device=device, dtype=torch.float32)
        if check_finite and not bool(torch.isfinite(x).all()):
            names = ["obs", "goal"] + (["velocity"] if self.velocity_dim else [])
            tensors = [obs, goal] + ([parts[1]] if self.velocity_dim else [])
            bad = [n for n, t in zip(names, tensors) if not bool(torch.isfinite(torch.as_tensor(t)).all())]
            raise ValueError(f"C3PO policy for {self.meta.get('env', '?')}: {' and '.join(bad)} hold NaN or inf")
        return self.net(x).to(obs.device)


    def predict(self, observation: dict[str, Any], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Stable-Baselines3's ``predict`` over a goal environment's dict observation (``c3po.gym_env``; one
        observation or a batch): the actions as a NumPy array, and no recurrent state. The policy is
        deterministic (the squashed mean) whatever ``deterministic`` says. Its ``observation`` entry holds the
        env's observation, then its velocities where the goal env observes them (``observe_velocity``)."""
        seen = np.asarray(observation["observation"], np.float32)
        if seen.shape[-1] < self.obs_dim + self.velocity_dim:
            raise ValueError(f"C3PO policy for {self.meta.get('env', '?')}: it observes "
                             f"{self.obs_dim + self.velocity_dim} numbers (with {self.velocity_dim} velocities), the "
                             f"goal env gives {seen.shape[-1]}; make the env with observe_velocity="
                             f"{bool(self.velocity_dim)}")
        obs = torch.as_tensor(seen[..., :self.obs_dim])
        velocity = torch.as_tensor(seen[..., self.obs_dim:self.obs_dim + self.velocity_dim]) if self.velocity_dim else None
        goal = torch.as_tensor(observation["desired_goal"], dtype=torch.float32)
        return self(obs, goal, velocity).cpu().numpy(), None


def load_policy(path: str, device: torch.device | str | None = None) -> GoalPolicy:
    """The policy of a C3PO run: ``path`` is its output folder or a ``policy.pt`` file. A folder's policy must
    belong to the checkpoint beside it (the same env steps): a write cut between the two files is an error
    that says to resume, not a silently older or newer policy."""
    file = os.path.join(path, POLICY_FILE) if os.path.isdir(path) else path
    net = read_policy(file, "C3PO policy", POLICY_KIND, LEGACY)
    checkpoint_steps = _checkpoint_steps(os.path.join(os.path.dirname(os.path.abspath(file)), CHECKPOINT))
    if checkpoint_steps is not None and checkpoint_steps != int(net.meta.get("env_steps", -1)):
        raise ValueError(f"{file} ({net.meta.get('env_steps')} env steps) does not belong to the checkpoint beside "
                         f"it ({checkpoint_steps} env steps): a write was cut between the two; resume the run "
                         f"(c3po train --resume) to write the policy of its checkpoint")
    try:
        obs_dim, velocity_dim = int(net.meta["obs_dim"]), int(net.meta["velocity_dim"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{file}: corrupt C3PO policy ({type(err).__name__}: {err})") from err
    policy = GoalPolicy(net, obs_dim, velocity_dim).eval()
    return policy.to(device) if device is not None else policy


def policy_env_steps(file: str) -> int | None:
    """The env steps a C3PO ``policy.pt`` was saved at, read from its header; None without a readable one."""
    try:
        return int(policy_header(file, "C3PO policy", LEGACY)[3].get("env_steps", -1))
    except (FileNotFoundError, ValueError):
        return None


def _checkpoint_steps(path: str) -> int | None:
    """The env steps of the C3PO checkpoint at ``path``, read without loading its tensors (memory-mapped);
    None where there is none or it cannot be read (``c3po train --resume`` reports that)."""
    if not os.path.isfile(path):
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        return int(ckpt["loop"]["env_steps"])
    except Exception:  # a damaged or foreign checkpoint is the resume's error to report, not the policy's
        return None


def call_policy(policy: Callable[..., Tensor], obs: Tensor, goal: Tensor, velocity: Tensor | None,
                check_finite: bool = True) -> Tensor:
    """``policy(obs, goal)``, or ``policy(obs, goal, velocity)`` for a policy that observes velocities (a
    ``GoalPolicy`` with ``velocity_dim``); other callables take (obs, goal). ``check_finite=False`` skips a
    GoalPolicy's check of its inputs (a collector's observations are finite by construction)."""
    if isinstance(policy, GoalPolicy):
        return policy(obs, goal, velocity if policy.velocity_dim else None, check_finite=check_finite)
    return policy(obs, goal)
