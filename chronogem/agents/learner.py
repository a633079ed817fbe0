"""The SAC learner: networks, temperature, optimisers and one gradient update over a batch of tensors.

The maths follows the usual SAC with twin critics and a learned temperature (Haarnoja et al. 2018):
critic targets ``r + gamma * (1 - terminated) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s'))`` with
``a' ~ pi(.|s')`` and target critics moved by Polyak averaging; actor loss ``alpha * log pi - min(Q1, Q2)``;
temperature loss ``-log alpha * (log pi + target_entropy)``, each a pure function in
``chronogem.agents.losses``. Only termination stops bootstrapping: an episode cut by the time limit still
bootstraps from its last observation.

``SAC.update`` is one function over tensors with no host synchronisation and every state written in
place, so that ``chronogem.agents.updates`` can compile it or capture it in a CUDA graph.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import warnings
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor, nn

from chronogem.agents import losses
from chronogem.agents.config import SACConfig, fourier
from chronogem.agents.networks import Actor, Critic, RunningNorm

Batch = dict[str, Tensor]  # ReplayBuffer.FIELDS -> (batch, ...) tensors
Losses = dict[str, Tensor]  # name -> () tensor


def cpu_has_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices natively (AVX512-BF16 or AMX tiles), as torch detects it."""
    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * online, every parameter at once, in place."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


class SAC:
    """Soft Actor-Critic: actor, twin critics and their targets, the temperature, three Adam optimisers
    and the observation normaliser, all on ``device``.

    Observations are given raw; ``act`` and ``update`` normalise them with ``obs_norm``, whose statistics
    the training loop (not ``update``) advances from the collected observations. On a GPU the optimisers
    are fused and capturable (one kernel per step, step counters on the device), and ``config.precision``
    "bf16" runs the update under bf16 autocast, on a GPU and on a CPU; torch's process-wide float32 matmul
    setting is left to the training loop that runs it (``chronogem.precision.matmul_precision``).
    """

    def __init__(self, obs_dim: int, action_dim: int, action_low: np.ndarray | Tensor,
                 action_high: np.ndarray | Tensor, config: SACConfig = SACConfig(),
                 device: torch.device | str | None = None,
                 grad_mean: Callable[[Tensor], Tensor] | None = None, obs_tie: tuple[int, ...] | None = None):
        self.config = config
        self.grad_mean = grad_mean
        """Data-parallel learning: the element-wise mean over processes (``Dist.mean``) applied to each
        optimiser's flattened gradients before its step, so that every process takes the step of the
        union of their batches (DDP's semantics). None: one process. ``obs_tie``: the normaliser's column
        tie (``RunningNorm``), e.g. a goal's columns standardised with the observation's statistics."""
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.target_entropy = float(-action_dim if config.target_entropy is None else config.target_entropy)
        self.actor = Actor(obs_dim, action_dim, config.hidden, torch.as_tensor(action_low),
                           torch.as_tensor(action_high), fourier(config)).to(self.device)
        self.critic = Critic(obs_dim, action_dim, config.hidden, fourier(config)).to(self.device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(config.init_alpha), device=self.device))
        self.obs_norm = RunningNorm(obs_dim, config.obs_clip, tie=obs_tie).to(self.device)
        on_gpu = self.device.type == "cuda"
        if config.precision == "bf16" and self.device.type == "cpu" and not cpu_has_bf16():
            warnings.warn("precision bf16 on a CPU without AVX512-BF16 or AMX: its bf16 products are emulated and "
                          "slower than float32's; precision tf32 (float32 on a CPU) is faster here", stacklevel=2)
        opt = dict(lr=config.lr, capturable=on_gpu, fused=True if on_gpu else None)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), **opt)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), **opt)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], **opt)
        self._compiled: dict[str | None, Callable[[Batch], Losses]] = {}

    @property
    def alpha(self) -> Tensor:
        """() the current temperature."""
        return self.log_alpha.detach().exp()

    def normalize(self, obs: Tensor) -> Tensor:
        """Observations as the networks see them."""
        return self.obs_norm(obs) if self.config.normalize_obs else obs

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        """(num, action_dim) actions for raw observations (num, obs_dim): sampled, or the squashed mean."""
        z = self.normalize(obs)
        return self.actor.deterministic(z) if deterministic else self.actor(z)[0]

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.config.precision == "bf16" and self.device.type in ("cuda", "cpu"):
            # No weight-cast cache: a cached cast would be a stale copy inside a replayed CUDA graph. A CPU
            # runs bf16 products fast only with AVX512-BF16 or AMX (docs/c3po.md, "bf16 updates on the CPU").
            return torch.autocast(self.device.type, dtype=torch.bfloat16, cache_enabled=False)
        return contextlib.nullcontext()

    def update(self, batch: Batch) -> Losses:
        """One gradient step of the critics, the actor and the temperature, then the Polyak update of the
        target critics, on a batch of raw transitions (``ReplayBuffer.FIELDS``). Returns () tensors:
        critic_loss, actor_loss, alpha_loss, alpha (after the step), q (mean Q of the batch), entropy
        (minus the mean log-density of fresh actions)."""
        cfg = self.config
        obs = self.normalize(batch["obs"])
        next_obs = self.normalize(batch["next_obs"])
        action, reward, terminated = batch["action"], batch["reward"], batch["terminated"]
        alpha = self.log_alpha.detach().exp()

        with torch.no_grad(), self._autocast():
            next_action, next_log_prob = self.actor(next_obs)
            tq1, tq2 = self.target_critic(next_obs, next_action)
        target = losses.critic_target(reward, terminated, tq1, tq2, next_log_prob, alpha, cfg.gamma)

        with self._autocast():
            q1, q2 = self.critic(obs, action)
        critic_loss = losses.critic_loss(q1, q2, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if self.grad_mean is not None:  # (checked here: on one process no graph break is added)
            self._average_grads(list(self.critic.parameters()))
        self.critic_optimizer.step()

        with self._autocast():
            new_action, log_prob = self.actor(obs)
            pq1, pq2 = self.critic(obs, new_action)
        actor_loss = losses.actor_loss(log_prob, pq1, pq2, alpha)
        self.actor_optimizer.zero_grad(set_to_none=True)
        # Gradients into the actor only: the critics were stepped already and must not accumulate these.
        actor_loss.backward(inputs=list(self.actor.parameters()))
        alpha_loss = losses.alpha_loss(self.log_alpha, log_prob, self.target_entropy)
        if cfg.learn_alpha:  # the temperature's gradient does not depend on the actor's step
            self.alpha_optimizer.zero_grad(set_to_none=True)
            alpha_loss.backward()
        if self.grad_mean is not None:  # one collective for the actor and the temperature together
            self._average_grads(list(self.actor.parameters()) + ([self.log_alpha] if cfg.learn_alpha else []))
        self.actor_optimizer.step()
        if cfg.learn_alpha:
            self.alpha_optimizer.step()

        polyak_update(self.target_critic, self.critic, cfg.tau)
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "alpha_loss": alpha_loss.detach(),
            "alpha": self.log_alpha.detach().exp(),
            "q": q1.detach().mean(),
            "entropy": -log_prob.detach().mean(),
        }

    @torch.compiler.disable  # a graph break: the collective runs eagerly between compiled pieces
    def _average_grads(self, params: list[nn.Parameter]) -> None:
        """Replace the gradients of ``params`` by their mean over processes (``grad_mean`` is set)."""
        grads = [p.grad for p in params if p.grad is not None]
        flat = self.grad_mean(torch.cat([g.reshape(-1) for g in grads]))
        for g, piece in zip(grads, flat.split([g.numel() for g in grads])):
            g.copy_(piece.view_as(g))

    def compiled_update(self, mode: str | None = None) -> Callable[[Batch], Losses]:
        """``update`` wrapped by ``torch.compile`` (``mode`` as there), built once per mode and cached.
        It computes the same step as ``update`` and shares every network and optimiser with it. With
        ``config.autotune`` on a GPU and no ``mode``, inductor autotunes its matrix products."""
        if mode not in self._compiled:
            if mode is None and self.config.autotune and self.device.type == "cuda":
                # options and mode exclude each other in torch.compile: autotuning goes through options.
                self._compiled[mode] = torch.compile(self.update, options={"max_autotune": True})
            else:
                self._compiled[mode] = torch.compile(self.update, mode=mode)
        return self._compiled[mode]

    def modules(self) -> list[nn.Module]:
        """Everything that must be identical on every process: networks, temperature, normaliser."""
        holder = nn.Module()
        holder.log_alpha = self.log_alpha
        return [self.actor, self.critic, self.target_critic, self.obs_norm, holder]

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: networks, target critics, temperature, optimisers, normaliser,
        and the config (as a dict, for reference)."""
        return {
            "config": dataclasses.asdict(self.config),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "alpha_optimizer": self.alpha_optimizer.state_dict(),
            "obs_norm": self.obs_norm.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` saved, in place (the optimisers keep pointing at these parameters)."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.obs_norm.load_state_dict(state["obs_norm"])
