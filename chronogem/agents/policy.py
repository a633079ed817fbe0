"""One policy artefact for every learner: a frozen actor with its observation normaliser.

``PolicyNet`` is what a training leaves behind to act with: C3PO's goal policies (``c3po.GoalPolicy`` wraps
one with the goal's checks), the imitation experts, and the frozen snapshots of RND's and SMM's policies.
``policy_parts`` / ``PolicyNet.from_parts`` are the one way its tensors and shapes go to a file and come back,
and ``policy_file`` / ``read_policy`` the one file format around them (``POLICY_FORMAT``): C3PO's ``policy.pt``
and an expert's ``expert.pt`` differ only in their ``meta`` (its ``kind`` says which is which).
"""

from __future__ import annotations

import copy
import json
from typing import Any, Callable, Mapping

import torch
from torch import Tensor, nn

from chronogem.agents.networks import Actor, RunningNorm
from chronogem.files import load_torch

POLICY_FORMAT = "chronogem.policy/1"
"""The format of every policy file: the ``policy_parts``, ``in_dim``, ``action_dim`` and ``meta`` (JSON: what
the policy is, its ``kind``, its env, how it was trained)."""

Legacy = Mapping[str, Callable[[dict], tuple[int, int, dict]]]
"""Readers of older formats: format name -> (saved dict -> in_dim, action_dim, meta)."""


def policy_parts(actor: Actor, obs_norm: RunningNorm, normalize_obs: bool) -> dict[str, Any]:
    """The actor's and the normaliser's tensors (on the CPU) and shapes, as saved in a policy file."""
    return {"hidden": tuple(m.out_features for m in actor.net if isinstance(m, nn.Linear))[:-1],
            "action_low": actor.low.detach().cpu(), "action_high": actor.high.detach().cpu(),
            "actor": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
            "obs_norm": {k: v.detach().cpu() for k, v in obs_norm.state_dict().items()},
            "obs_clip": obs_norm.clip, "obs_tie": obs_norm.tie, "normalize_obs": bool(normalize_obs),
            "fourier": actor.fourier}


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
        return self.actor.obs_dim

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
            fourier = parts.get("fourier")  # absent from files written before the features existed
            actor = Actor(in_dim, action_dim, tuple(parts["hidden"]), parts["action_low"], parts["action_high"],
                          (int(fourier[0]), float(fourier[1])) if fourier is not None else None)
            actor.load_state_dict(parts["actor"])
            tie = parts.get("obs_tie")
            norm = RunningNorm(in_dim, parts["obs_clip"], tie=tuple(tie) if tie is not None else None)
            norm.load_state_dict(parts["obs_norm"])
        except (RuntimeError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{what} ({type(err).__name__}: {str(err).splitlines()[0]})") from err
        return cls(actor, norm, bool(parts["normalize_obs"]), meta).eval()


def policy_file(net: PolicyNet) -> dict[str, Any]:
    """What a policy file holds (``torch.save`` it; ``read_policy`` reads it): ``net``'s parts on the CPU, its
    sizes, and its ``meta`` as JSON (values JSON cannot hold written as strings)."""
    return {"format": POLICY_FORMAT, "in_dim": net.in_dim, "action_dim": net.action_dim,
            **policy_parts(net.actor, net.obs_norm, net.normalize_obs), "meta": json.dumps(net.meta, default=str)}


def policy_header(file: str, what: str,
                  legacy: Legacy | None = None) -> tuple[dict[str, Any], int, int, dict[str, Any]]:
    """A policy file's saved dict, in_dim, action_dim and meta, without building the network; a file of
    another format (other than one of ``legacy``'s) or a damaged header is a ValueError naming ``what``."""
    legacy = dict(legacy or {})
    saved = load_torch(file, (POLICY_FORMAT, *legacy), what)
    try:
        if saved["format"] == POLICY_FORMAT:
            in_dim, action_dim, meta = int(saved["in_dim"]), int(saved["action_dim"]), json.loads(saved["meta"])
        else:
            in_dim, action_dim, meta = legacy[saved["format"]](saved)
        if not isinstance(meta, dict):
            raise TypeError(f"meta is a {type(meta).__name__}, not a dict")
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{file}: corrupt {what} ({type(err).__name__}: {err})") from err
    return saved, in_dim, action_dim, meta


def read_policy(file: str, what: str, kind: str, legacy: Legacy | None = None) -> PolicyNet:
    """The ``PolicyNet`` of a policy file whose meta's ``kind`` is ``kind`` (a file of another kind, e.g. an
    expert's where a C3PO policy is wanted, is a ValueError that says what it holds)."""
    saved, in_dim, action_dim, meta = policy_header(file, what, legacy)
    if meta.get("kind") != kind:
        raise ValueError(f"{file}: not the {what} asked for: it holds a policy of kind {meta.get('kind')!r}, "
                         f"not {kind!r}")
    return PolicyNet.from_parts(in_dim, action_dim, saved, meta, what=f"{file}: corrupt {what}")

