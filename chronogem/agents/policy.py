"""One policy artefact for every learner: a frozen actor with its observation normaliser.

``PolicyNet`` is what a training leaves behind to act with: C3PO's goal policies (``c3po.GoalPolicy`` wraps
one with the goal's checks), the imitation experts, and the frozen snapshots of RND's and SMM's policies.
``policy_parts`` / ``PolicyNet.from_parts`` are the one way its tensors and shapes go to a file and come back
(each file format adds its own header and metadata around them).
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import Tensor, nn

from chronogem.agents.networks import Actor, RunningNorm


def policy_parts(actor: Actor, obs_norm: RunningNorm, normalize_obs: bool) -> dict[str, Any]:
    """The actor's and the normaliser's tensors (on the CPU) and shapes, as saved in a policy file."""
    return {"hidden": tuple(m.out_features for m in actor.net if isinstance(m, nn.Linear))[:-1],
            "action_low": actor.low.detach().cpu(), "action_high": actor.high.detach().cpu(),
            "actor": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
            "obs_norm": {k: v.detach().cpu() for k, v in obs_norm.state_dict().items()},
            "obs_clip": obs_norm.clip, "obs_tie": obs_norm.tie, "normalize_obs": bool(normalize_obs)}


class PolicyNet(nn.Module):
    """Inputs (..., in_dim) -> actions (..., action_dim) inside the action box: the actor on the normalised
    inputs, its squashed mean (``deterministic``) or a sample. Computes on the actor's device, answers on
    the input's; no gradients."""

    def __init__(self, actor: Actor, obs_norm: RunningNorm, normalize_obs: bool, meta: dict[str, Any] | None = None,
                 deterministic: bool = True):
        super().__init__()
        self.actor = actor
        self.obs_norm = obs_norm
        self.normalize_obs = bool(normalize_obs)
        self.deterministic = deterministic
        self.meta = dict(meta or {})
        """Where the policy comes from (env, env_overrides, env steps, ...)."""

    @property
    def in_dim(self) -> int:
        return self.actor.net[0].in_features

    @property
    def action_dim(self) -> int:
        return self.actor.action_dim

    @torch.no_grad()
    def forward(self, x: Tensor) -> Tensor:
        x = torch.as_tensor(x)
        z = x.to(device=self.actor.low.device, dtype=torch.float32)
        lead = z.shape[:-1]
        z = z.reshape(-1, self.in_dim)
        z = self.obs_norm(z) if self.normalize_obs else z
        action = self.actor.deterministic(z) if self.deterministic else self.actor(z)[0]
        return action.reshape(*lead, self.action_dim).to(x.device)

    @classmethod
    def of(cls, learner: Any, deterministic: bool = True, meta: dict[str, Any] | None = None) -> "PolicyNet":
        """A frozen copy of a learner's (``SAC``'s) policy as it is now, on its device."""
        return cls(copy.deepcopy(learner.actor).eval(), copy.deepcopy(learner.obs_norm),
                   learner.config.normalize_obs, meta, deterministic).eval()

    @classmethod
    def from_parts(cls, in_dim: int, action_dim: int, parts: dict[str, Any], meta: dict[str, Any] | None = None,
                   what: str = "corrupt policy") -> "PolicyNet":
        """The policy of ``policy_parts`` output (read back from a file); a part that does not fit is a
        ValueError that starts with ``what``."""
        try:
            actor = Actor(in_dim, action_dim, tuple(parts["hidden"]), parts["action_low"], parts["action_high"])
            actor.load_state_dict(parts["actor"])
            tie = parts.get("obs_tie")
            norm = RunningNorm(in_dim, parts["obs_clip"], tie=tuple(tie) if tie is not None else None)
            norm.load_state_dict(parts["obs_norm"])
        except (RuntimeError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{what} ({type(err).__name__}: {str(err).splitlines()[0]})") from err
        return cls(actor, norm, bool(parts["normalize_obs"]), meta).eval()
