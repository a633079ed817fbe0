"""One generic Soft Actor-Critic in torch, fed by many JAX environments running in parallel.

The learner (``SAC``) knows nothing about where transitions come from: RND and SMM give it intrinsic
rewards, C3PO goal-conditioned ones, imitation experts a task reward. What they share is a ``Task``
(a batched JAX simulation plus a torch reward) and the ``Collector`` that steps ``num_envs`` copies of it
at once: actions are computed in torch, handed to JAX through ``chronogem.bridge`` (zero copy), the jitted
step runs, next observations come back the same way, and finished or diverged envs are reset inside one
more jitted function. Nothing in a collect/update cycle waits on the host; ``train`` reads numbers back
only when it logs.

The maths follows the usual SAC with twin critics and a learned temperature (Haarnoja et al. 2018):
critic targets ``r + gamma * (1 - terminated) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s'))`` with
``a' ~ pi(.|s')`` and target critics moved by Polyak averaging; actor loss ``alpha * log pi - min(Q1, Q2)``;
temperature loss ``-log alpha * (log pi + target_entropy)``. Only termination stops bootstrapping: an
episode cut by the time limit still bootstraps from its last observation.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Any, Callable, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor, nn

from chronogem import bridge
from chronogem.envs.core import Env

PyTree = Any
Policy = Callable[[Tensor], Tensor]  # (num, obs_dim) observations -> (num, action_dim) actions
RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]  # (obs, action, next_obs) -> (num,) reward

# Bounds of the policy's log standard deviation: below -5 the policy is deterministic for every purpose
# and the log-density explodes; above 2 the tanh squashing turns it into a bang-bang policy.
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of SAC and of its training loop. The defaults are the usual ones for MuJoCo."""

    hidden: tuple[int, ...] = (256, 256)
    """Widths of the hidden layers of the actor and of each critic."""

    lr: float = 3e-4
    """Adam learning rate of the actor, the critics and the temperature."""

    gamma: float = 0.99
    """Discount factor."""

    tau: float = 0.005
    """Polyak step of the target critics: target <- (1 - tau) * target + tau * critic, once per update."""

    batch_size: int = 256
    """Transitions per gradient update."""

    buffer_size: int = 2**20
    """Capacity of the replay buffer, in transitions (the oldest are overwritten)."""

    init_alpha: float = 1.0
    """Initial entropy temperature alpha."""

    target_entropy: float | None = None
    """Entropy the temperature is tuned towards; None: -action_dim."""

    learn_alpha: bool = True
    """Tune alpha by gradient descent towards ``target_entropy``; False keeps it at ``init_alpha``."""

    normalize_obs: bool = True
    """Standardise observations with running statistics (``RunningNorm``) before the networks see them."""

    obs_clip: float = 10.0
    """Standardised observations are clipped to [-obs_clip, obs_clip]."""

    updates_per_step: float = 1.0
    """Gradient updates per vectorised env step (one step of all ``num_envs`` envs). May be fractional
    (0.25: one update every four steps) or above one; the fraction is carried over between steps."""

    learning_starts: int = 1000
    """Transitions collected (with uniform random actions) before the first update."""

    compile: bool = True
    """Accelerate the update (``compile_mode``) when the learner sits on a GPU (on a CPU the update stays
    eager: compilation costs more than it saves on the small networks it would speed up)."""

    compile_mode: str = "cuda-graph"
    """How the update is accelerated on a GPU (``UPDATE_MODES``): a torch.compile mode ("default",
    "reduce-overhead", "max-autotune"), or the whole update captured by hand in one CUDA graph, of eager
    kernels ("cuda-graph") or of compiled ones ("cuda-graph-compiled"). At C3PO's sizes on an H100 the
    hand capture ran the update 6.8x faster than eager, "reduce-overhead" 2.9x, "default" 1.6x
    (benchmarks/results/c3po_speed_gpu_h100_tf32_cuda_graph.md); the small networks of the baselines and
    experts are even more bound by kernel launches, which the capture removes."""

    seed: int = 0
    """Seed of torch (initialisation, exploration noise, minibatches) and of the collector's JAX key."""


# --------------------------------------------------------------------------------------------------------
# Observation normalisation
# --------------------------------------------------------------------------------------------------------


class RunningNorm(nn.Module):
    """Running per-coordinate mean and variance of a stream of observations, and the clipped
    standardisation they define.

    Statistics are float64 buffers (saved with the module) merged batch by batch with Chan et al.'s
    parallel update, so they stay exact over billions of samples; ``update`` runs on the device without
    host synchronisation. Before the first update the map is the identity (mean 0, variance 1).
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        if dim < 1:
            raise ValueError(f"RunningNorm: dim must be >= 1, got {dim}")
        self.dim = dim
        self.clip = float(clip)
        self.eps = float(eps)
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor, mask: Tensor | None = None,
               reduce: Callable[[Tensor], Tensor] | None = None) -> None:
        """Merge the rows of ``x`` (batch, dim), or those where ``mask`` (batch,) is true, into the
        statistics. With ``reduce`` (a sum over processes, ``Dist.sum``) the merged batch is the union of
        every process's rows, so the statistics stay identical everywhere: two passes (count and sum, then
        centred squares), as exact as on one process."""
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"RunningNorm.update: x must have shape (batch, {self.dim}), got {tuple(x.shape)}")
        x = x.to(torch.float64)
        w = torch.ones(x.shape[0], dtype=x.dtype, device=x.device) if mask is None else mask.to(x.dtype)
        x = torch.where(w[:, None] > 0, x, torch.zeros_like(x))  # masked-out rows may hold NaN
        first = torch.cat([w.sum()[None], (w[:, None] * x).sum(0)])
        if reduce is not None:
            first = reduce(first)
        n_b = first[0]
        mean_b = first[1:] / n_b.clamp(min=1.0)
        second = (w[:, None] * (x - mean_b) ** 2).sum(0)
        var_b = (reduce(second) if reduce is not None else second) / n_b.clamp(min=1.0)
        n_a = self.count
        n = n_a + n_b
        inv_n = 1.0 / n.clamp(min=1.0)
        delta = mean_b - self.mean
        mean = self.mean + delta * (n_b * inv_n)
        m2 = self.var * n_a + var_b * n_b + delta**2 * (n_a * n_b * inv_n)
        # An empty merge into empty statistics must keep the identity map, not collapse the variance to 0.
        var = torch.where(n > 0, m2 * inv_n, self.var)
        self.mean.copy_(mean)
        self.var.copy_(var)
        self.count.copy_(n)

    def forward(self, x: Tensor) -> Tensor:
        """(..., dim) standardised and clipped ``x``, in ``x``'s dtype."""
        z = (x - self.mean.to(x.dtype)) * torch.rsqrt(self.var.to(x.dtype) + self.eps)
        return z.clamp(-self.clip, self.clip)


# --------------------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------------------


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """A ReLU multilayer perceptron with the given hidden widths and a linear output."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def _log_one_minus_tanh_sq(u: Tensor) -> Tensor:
    """log(1 - tanh(u)^2), stable for large |u| where the direct form underflows to log(0)."""
    return 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))


class Actor(nn.Module):
    """A tanh-squashed diagonal Gaussian policy rescaled to the action box [low, high].

    The network outputs a mean and a log standard deviation per action coordinate; the log standard
    deviation is squashed smoothly into [LOG_STD_MIN, LOG_STD_MAX] (a tanh rather than a hard clamp, so its
    gradient never vanishes at the bounds). Takes observations as the networks see them (already
    normalised: ``SAC`` does that).
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], low: Tensor, high: Tensor):
        super().__init__()
        low = torch.as_tensor(low, dtype=torch.float32).reshape(action_dim)
        high = torch.as_tensor(high, dtype=torch.float32).reshape(action_dim)
        if not bool(torch.all(high > low)):
            raise ValueError(f"Actor: action bounds need high > low, got low={low.tolist()} high={high.tolist()}")
        self.action_dim = action_dim
        self.net = mlp(obs_dim, hidden, 2 * action_dim)
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("center", (high + low) / 2)

    def _mean_log_std(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        mean, raw = self.net(obs).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)
        return mean, log_std

    def _rescale(self, squashed: Tensor) -> Tensor:
        # The clamp only absorbs rounding of center + scale * (+-1) past the bounds.
        return torch.clamp(self.center + self.scale * squashed, self.low, self.high)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """A reparameterised sample: actions (batch, action_dim) and their log-density (batch,) under the
        policy, in the rescaled action space."""
        mean, log_std = self._mean_log_std(obs)
        noise = torch.randn_like(mean)
        u = mean + log_std.exp() * noise
        gauss_log_prob = (-0.5 * noise**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # Change of variables u -> tanh(u) -> center + scale * tanh(u).
        log_det = (_log_one_minus_tanh_sq(u) + torch.log(self.scale)).sum(-1)
        return self._rescale(torch.tanh(u)), gauss_log_prob - log_det

    def deterministic(self, obs: Tensor) -> Tensor:
        """(batch, action_dim) the squashed mean action (for evaluation)."""
        mean, _ = self._mean_log_std(obs)
        return self._rescale(torch.tanh(mean))


class _StackedLinear(nn.Module):
    """``members`` independent linear layers applied in one batched matmul: (members, batch, in) ->
    (members, batch, out). Initialised like ``nn.Linear``."""

    def __init__(self, members: int, in_dim: int, out_dim: int):
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(members, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class Critic(nn.Module):
    """Twin Q networks Q1, Q2 over (observation, action). Both networks are evaluated together as one
    stacked MLP (a batched matmul per layer instead of two kernels), with independent weights."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []
        in_dim = obs_dim + action_dim
        for width in hidden:
            layers += [_StackedLinear(2, in_dim, width), nn.ReLU()]
            in_dim = width
        layers.append(_StackedLinear(2, in_dim, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """(batch,) Q1 and (batch,) Q2 of observations (batch, obs_dim) and actions (batch, action_dim)."""
        x = torch.cat([obs, action], dim=-1)
        q = self.net(x.expand(2, *x.shape)).squeeze(-1)  # (2, batch)
        return q[0], q[1]


# --------------------------------------------------------------------------------------------------------
# Replay buffer
# --------------------------------------------------------------------------------------------------------


class ReplayBuffer:
    """A ring buffer of transitions in preallocated tensors on one device.

    ``add`` takes a whole batch at once and an optional ``keep`` mask. Kept rows are packed contiguously at
    the write pointer (their slots come from a prefix sum over ``keep``) and dropped rows are all written to
    one extra sink row past the end, so the stored transitions always fill slots [0, size) and ``sample``
    draws uniformly from exactly those. The pointer and the size are device tensors: neither ``add`` nor
    ``sample`` synchronises with the host. ``sample`` on an empty buffer returns zeros (the training loop
    waits for ``learning_starts`` first).
    """

    FIELDS = ("obs", "action", "reward", "next_obs", "terminated")

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, device: torch.device | str | None = None):
        if capacity < 1:
            raise ValueError(f"ReplayBuffer: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        rows = self.capacity + 1  # the last row is the sink for dropped transitions
        f32 = dict(dtype=torch.float32, device=self.device)
        self.obs = torch.zeros(rows, obs_dim, **f32)
        self.action = torch.zeros(rows, action_dim, **f32)
        self.reward = torch.zeros(rows, **f32)
        self.next_obs = torch.zeros(rows, obs_dim, **f32)
        self.terminated = torch.zeros(rows, dtype=torch.bool, device=self.device)
        self._written = torch.zeros((), dtype=torch.int64, device=self.device)  # kept transitions ever
        self.offered = 0
        """Transitions passed to ``add`` so far, kept or not: a host-side upper bound on the size."""

    def size(self) -> Tensor:
        """() int64 tensor: how many transitions are stored (reading it on the host synchronises)."""
        return torch.clamp(self._written, max=self.capacity)

    def add(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor, terminated: Tensor,
            keep: Tensor | None = None) -> None:
        """Store a batch of n transitions: obs (n, obs_dim), action (n, action_dim), reward (n,), next_obs
        (n, obs_dim), terminated (n,) bool; only the rows where ``keep`` (n,) bool is true, if given."""
        n = obs.shape[0]
        if n > self.capacity:
            raise ValueError(f"ReplayBuffer.add: a batch of {n} transitions exceeds the capacity {self.capacity}")
        if keep is None:
            slot = (self._written + torch.arange(n, device=self.device)) % self.capacity
            added: Tensor | int = n
        else:
            keep = keep.to(device=self.device, dtype=torch.bool)
            rank = torch.cumsum(keep.to(torch.int64), 0)  # 1-based rank of each kept row
            slot = torch.where(keep, (self._written + rank - 1) % self.capacity, self.capacity)
            added = rank[-1]
        values = (obs, action, reward, next_obs, terminated)
        for name, value in zip(self.FIELDS, values):
            store = getattr(self, name)
            store.index_copy_(0, slot, value.to(device=self.device, dtype=store.dtype).reshape(n, *store.shape[1:]))
        self._written += added
        self.offered += n

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """``batch_size`` stored transitions drawn uniformly with replacement, as a dict of tensors keyed
        by ``FIELDS``."""
        u = torch.rand(batch_size, generator=generator, device=self.device, dtype=torch.float64)
        idx = (u * self.size()).to(torch.int64)  # u < 1, so idx < size
        return {name: getattr(self, name)[idx] for name in self.FIELDS}

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (slots [0, size), as CPU tensors), the write counter and ``offered``, so
        that a restored buffer samples and overwrites exactly as this one would. Reads the size back from
        the device: call it at checkpoint time, not inside the loop."""
        n = int(self.size())
        out: dict[str, Any] = {name: getattr(self, name)[:n].cpu().clone() for name in self.FIELDS}
        out.update(capacity=self.capacity, written=self._written.cpu().clone(), offered=self.offered)
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` saved into this buffer (same capacity and widths)."""
        if state["capacity"] != self.capacity:
            raise ValueError(f"ReplayBuffer.load_state_dict: saved capacity {state['capacity']}, this buffer "
                             f"holds {self.capacity}")
        for name in self.FIELDS:
            store, saved = getattr(self, name), state[name]
            if saved.shape[1:] != store.shape[1:] or saved.shape[0] > self.capacity:
                raise ValueError(f"ReplayBuffer.load_state_dict: {name} has shape {tuple(saved.shape)}, this "
                                 f"buffer stores {tuple(store.shape[1:])} per row")
            store[: saved.shape[0]].copy_(saved.to(device=self.device, dtype=store.dtype))
        self._written.copy_(state["written"].to(self.device))
        self.offered = int(state["offered"])


# --------------------------------------------------------------------------------------------------------
# The learner
# --------------------------------------------------------------------------------------------------------


def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * online, parameter by parameter, in place."""
    with torch.no_grad():
        for t, p in zip(target.parameters(), online.parameters()):
            t.lerp_(p, tau)


class SAC:
    """Soft Actor-Critic: actor, twin critics and their targets, the temperature, three Adam optimisers
    and the observation normaliser, all on ``device``.

    Observations are given raw; ``act`` and ``update`` normalise them with ``obs_norm``, whose statistics
    the training loop (not ``update``) advances from the collected observations.
    """

    def __init__(self, obs_dim: int, action_dim: int, action_low: np.ndarray | Tensor,
                 action_high: np.ndarray | Tensor, config: SACConfig = SACConfig(),
                 device: torch.device | str | None = None,
                 grad_mean: Callable[[Tensor], Tensor] | None = None):
        if config.compile_mode not in UPDATE_MODES:
            raise ValueError(f"SACConfig.compile_mode must be one of {UPDATE_MODES}, got {config.compile_mode!r}")
        self.config = config
        self.grad_mean = grad_mean
        """Data-parallel learning: the element-wise mean over processes (``Dist.mean``) applied to each
        optimiser's flattened gradients before its step, so that every process takes the step of the
        union of their batches (DDP's semantics). None: one process."""
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.target_entropy = float(-action_dim if config.target_entropy is None else config.target_entropy)
        self.actor = Actor(obs_dim, action_dim, config.hidden, torch.as_tensor(action_low),
                           torch.as_tensor(action_high)).to(self.device)
        self.critic = Critic(obs_dim, action_dim, config.hidden).to(self.device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(config.init_alpha), device=self.device))
        self.obs_norm = RunningNorm(obs_dim, config.obs_clip).to(self.device)
        # On a GPU the optimiser state lives on the device, so a compiled or graph-captured update never
        # reads a step counter from the host.
        opt = dict(lr=config.lr, capturable=self.device.type == "cuda")
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), **opt)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), **opt)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], **opt)
        self._compiled: dict[str | None, Callable[[dict[str, Tensor]], dict[str, Tensor]]] = {}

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

    def update(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """One gradient step of the critics, the actor and the temperature, then the Polyak update of the
        target critics, on a batch of raw transitions (``ReplayBuffer.FIELDS``). Returns () tensors:
        critic_loss, actor_loss, alpha_loss, alpha (after the step), q (mean Q of the batch), entropy
        (minus the mean log-density of fresh actions)."""
        cfg = self.config
        obs = self.normalize(batch["obs"])
        next_obs = self.normalize(batch["next_obs"])
        action, reward, terminated = batch["action"], batch["reward"], batch["terminated"]
        alpha = self.log_alpha.detach().exp()

        with torch.no_grad():
            next_action, next_log_prob = self.actor(next_obs)
            tq1, tq2 = self.target_critic(next_obs, next_action)
            soft_value = torch.minimum(tq1, tq2) - alpha * next_log_prob
            target = reward + cfg.gamma * (~terminated).to(reward.dtype) * soft_value

        q1, q2 = self.critic(obs, action)
        critic_loss = 0.5 * ((q1 - target) ** 2).mean() + 0.5 * ((q2 - target) ** 2).mean()
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if self.grad_mean is not None:  # (checked here: on one process no graph break is added)
            self._average_grads(list(self.critic.parameters()))
        self.critic_optimizer.step()

        new_action, log_prob = self.actor(obs)
        pq1, pq2 = self.critic(obs, new_action)
        actor_loss = (alpha * log_prob - torch.minimum(pq1, pq2)).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        # Gradients into the actor only: the critics were stepped already and must not accumulate these.
        actor_loss.backward(inputs=list(self.actor.parameters()))
        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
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

    def compiled_update(self, mode: str | None = None) -> Callable[[dict[str, Tensor]], dict[str, Tensor]]:
        """``update`` wrapped by ``torch.compile`` (``mode`` as there), built once per mode and cached.
        It computes the same step as ``update`` and shares every network and optimiser with it."""
        if mode not in self._compiled:
            self._compiled[mode] = torch.compile(self.update, mode=mode)
        return self._compiled[mode]

    def graphed_update(self, compiled: bool = False, warmup: int = 3) -> "GraphedUpdate":
        """``update`` captured whole (both backward passes and the three optimiser steps) in one CUDA graph
        and replayed: see ``GraphedUpdate``. ``compiled``: capture the ``torch.compile`` (default mode)
        kernels instead of the eager ones."""
        return GraphedUpdate(self, self.compiled_update(None) if compiled else self.update, warmup)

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


# The ways to run the update on a GPU: torch.compile's modes, and the whole update captured by hand in one
# CUDA graph (of eager or of compiled kernels).
GRAPH_MODES = ("cuda-graph", "cuda-graph-compiled")
UPDATE_MODES = ("default", "reduce-overhead", "max-autotune") + GRAPH_MODES


def fast_update(sac: SAC, mode: str = "default") -> Callable[[dict[str, Tensor]], dict[str, Tensor]]:
    """The learner's update accelerated with ``mode`` (``UPDATE_MODES``). Under "reduce-overhead" each call
    is marked as a new step, so replaying torch's CUDA graphs may overwrite the previous call's outputs
    (training loops keep only the latest losses) instead of raising. "cuda-graph" and
    "cuda-graph-compiled" capture the whole update in one CUDA graph by hand (``SAC.graphed_update``)."""
    if mode not in UPDATE_MODES:
        raise ValueError(f"compile_mode must be one of {UPDATE_MODES}, got {mode!r}")
    if mode in GRAPH_MODES:
        return sac.graphed_update(compiled=mode == "cuda-graph-compiled")
    fn = sac.compiled_update(None if mode == "default" else mode)
    if mode != "reduce-overhead":
        return fn

    def update(batch: dict[str, Tensor]) -> dict[str, Tensor]:
        torch.compiler.cudagraph_mark_step_begin()
        return fn(batch)

    return update


def learner_update(sac: SAC) -> Callable[[dict[str, Tensor]], dict[str, Tensor]]:
    """The update a training loop calls: ``fast_update`` with ``config.compile_mode`` on a GPU when
    ``config.compile`` is on, else the eager ``SAC.update``."""
    if sac.config.compile and sac.device.type == "cuda":
        return fast_update(sac, sac.config.compile_mode)
    return sac.update


class GraphedUpdate:
    """``SAC.update`` (or a compiled version of it) recorded once in one CUDA graph and replayed.

    ``torch.compile(mode="reduce-overhead")`` cannot put the whole step in one graph: each
    ``optimizer.step`` is a graph break (torch.optim's ``_use_grad`` wrapper), so it replays several graphs
    with Python in between. Captured by hand (PyTorch's "whole network capture"), the step is one replay:
    the batch is copied into static input tensors, the graph replayed, and the losses copied out. This
    needs what ``SAC`` provides on a GPU: capturable Adam (step counters on the device), the Polyak update
    and the normaliser's statistics written in place (the graph reads fixed addresses), and no host
    synchronisation inside ``update``. The first ``warmup`` calls run the update normally on a side stream
    (real updates: they allocate the optimiser state and, if compiled, compile); the next call captures the
    graph and replays it. Whatever changes the learner afterwards must keep its tensors: a module's
    ``load_state_dict`` copies in place, an optimiser's does not (build a new ``GraphedUpdate`` after it)."""

    def __init__(self, sac: SAC, fn: Callable[[dict[str, Tensor]], dict[str, Tensor]], warmup: int = 3):
        if sac.device.type != "cuda":
            raise ValueError(f"GraphedUpdate: CUDA graphs need the learner on a GPU, it is on {sac.device}")
        if sac.grad_mean is not None:
            raise ValueError("GraphedUpdate: the data-parallel update (grad_mean) is not captured; use "
                             "torch.compile or the eager update with several processes")
        if warmup < 1:
            raise ValueError(f"GraphedUpdate: warmup must be >= 1 (the optimiser state must exist), got {warmup}")
        self.fn = fn
        self.warmup = warmup
        self.calls = 0
        self.graph: torch.cuda.CUDAGraph | None = None
        self._static: dict[str, Tensor] | None = None
        self._keys: list[str] = []
        self._packed: Tensor | None = None

    def _load(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        if self._static is None:
            self._static = {k: v.clone() for k, v in batch.items()}
            return self._static
        if batch.keys() != self._static.keys() or any(v.shape != self._static[k].shape for k, v in batch.items()):
            shapes = {k: tuple(v.shape) for k, v in self._static.items()}
            raise ValueError(f"GraphedUpdate: every batch must have the fields and shapes of the first, {shapes}")
        for k, v in batch.items():
            self._static[k].copy_(v)
        return self._static

    def _capture(self, static: dict[str, Tensor]) -> None:
        # Autograd's gradient-accumulator nodes can hold a stale stream from earlier use. On an H100 with
        # torch 2.11, a capture after eager and reduce-overhead updates of the same learner on the default
        # stream failed ("operation would make the legacy stream depend on a capturing blocking stream"),
        # most likely for this reason. Newer torch can redirect such stale streams to the capturing one
        # (pytorch/pytorch#180090); where it cannot, capture a learner that has not stepped yet.
        override = getattr(torch.autograd.graph, "set_override_stale_capture_stream", None)
        if override is not None:
            override(True)
        graph = torch.cuda.CUDAGraph()
        try:
            # "thread_local": only this thread's unsafe CUDA calls break the capture (JAX's runtime threads
            # in the same process go on with their own streams).
            with torch.cuda.graph(graph, capture_error_mode="thread_local"):
                out = self.fn(static)
                self._keys = list(out)
                self._packed = torch.stack([out[k].float() for k in self._keys])
        finally:
            if override is not None:
                override(False)
        self.graph = graph

    def __call__(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        static = self._load(batch)
        if self.graph is None and self.calls < self.warmup:
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                out = {k: v.clone() for k, v in self.fn(static).items()}
            torch.cuda.current_stream().wait_stream(side)
            self.calls += 1
            return out
        if self.graph is None:
            self._capture(static)
        self.graph.replay()  # capturing only records the kernels: this replay is this call's update
        self.calls += 1
        assert self._packed is not None
        return dict(zip(self._keys, self._packed.clone().unbind()))


# --------------------------------------------------------------------------------------------------------
# Tasks and parallel collection
# --------------------------------------------------------------------------------------------------------


@runtime_checkable
class Task(Protocol):
    """What SAC trains on: a batched JAX simulation seen through a policy observation, and a torch reward.

    ``reset``, ``step`` and ``observe`` are pure and jittable; the state is any pytree whose leaves share a
    leading axis of length ``num`` (an env State, possibly with task data such as goals)."""

    obs_dim: int
    action_dim: int
    action_low: np.ndarray  # (action_dim,)
    action_high: np.ndarray  # (action_dim,)

    def reset(self, key: jax.Array, num: int) -> PyTree:
        """``num`` fresh states (and task data) drawn with ``key``."""
        ...

    def step(self, state: PyTree, action: jax.Array) -> PyTree:
        """Advance every state by one step; ``action`` is (num, action_dim)."""
        ...

    def observe(self, state: PyTree) -> jax.Array:
        """(num, obs_dim) what the policy observes."""
        ...

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        """(num,) rewards and (num,) bool terminations of transitions obs -> next_obs under action."""
        ...


class EnvTask:
    """A chronogem Env with a torch reward on (obs, action, next_obs); never terminates (episodes end by
    the collector's time limit)."""

    def __init__(self, env: Env, reward_fn: RewardFn):
        self.env = env
        self.reward_fn = reward_fn
        self.obs_dim = env.obs_dim
        self.action_dim = env.action_dim
        self.action_low = np.asarray(env.action_low, np.float32)
        self.action_high = np.asarray(env.action_high, np.float32)

    def reset(self, key: jax.Array, num: int) -> PyTree:
        return self.env.reset(key, num)

    def step(self, state: PyTree, action: jax.Array) -> PyTree:
        return self.env.step(state, action)

    def observe(self, state: PyTree) -> jax.Array:
        return self.env.observe(state)

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        r = self.reward_fn(obs, action, next_obs)
        return r, torch.zeros(r.shape, dtype=torch.bool, device=r.device)


def finite_rows(tree: PyTree) -> jax.Array:
    """(num,) true where every floating-point leaf of the batched pytree is finite."""
    ok = None
    for leaf in jax.tree_util.tree_leaves(tree):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            row = jnp.all(jnp.isfinite(leaf.reshape(leaf.shape[0], -1)), axis=1)
            ok = row if ok is None else ok & row
    if ok is None:
        raise ValueError("finite_rows: the pytree has no floating-point leaf")
    return ok


def where_rows(mask: jax.Array, a: PyTree, b: PyTree) -> PyTree:
    """Row-wise select between two batched pytrees of the same structure: a where ``mask`` (num,), else b."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


def _reset_observed(task: Task, key: jax.Array, num: int) -> tuple[PyTree, jax.Array]:
    state = task.reset(key, num)
    return state, task.observe(state)


def _step_observed(task: Task, state: PyTree, action: jax.Array) -> tuple[PyTree, jax.Array, jax.Array]:
    state = task.step(state, action)
    obs = task.observe(state)
    return state, obs, finite_rows(state) & jnp.all(jnp.isfinite(obs), axis=1)


def _reset_done(task: Task, num: int, state: PyTree, done: jax.Array, key: jax.Array) -> tuple[PyTree, jax.Array]:
    # Fixed shapes: a fresh batch is drawn for every env and kept only where done, so this compiles once.
    fresh = task.reset(key, num)
    state = where_rows(done, fresh, state)
    return state, task.observe(state)


class Collector:
    """Steps ``num_envs`` copies of a task in lockstep with a torch policy, resetting finished envs.

    The batched JAX state, the current observations, per-env step counters and running returns all stay
    on the device. Each ``collect`` runs two jitted functions (the step, then the reset of finished envs),
    each compiled once. Envs end their episode when the task terminates them or after ``episode_length``
    steps (truncation; the transition still bootstraps). An env whose next state holds a non-finite value
    has diverged: its transition is marked not to be kept, it is reset, and ``diverged`` counts it; its
    episode is not reported as finished.

    The reset draws a fresh state for every env at every step and keeps it only where an env is done:
    fixed shapes, so one compilation and no branch on the host, at the price of one batched reset per step
    (cheaper than a step for the bodies, which reset with one forward pass and step several substeps).
    ``device`` is where the returned tensors live; by default the device JAX simulates on, so nothing is
    copied.
    """

    def __init__(self, task: Task, num_envs: int, episode_length: int, key: jax.Array,
                 device: torch.device | str | None = None):
        if num_envs < 1 or episode_length < 1:
            raise ValueError(f"Collector: num_envs and episode_length must be >= 1, got {num_envs}, {episode_length}")
        self.task = task
        self.num_envs = num_envs
        self.episode_length = episode_length
        self._reset_fn = jax.jit(lambda k: _reset_observed(task, k, num_envs))
        self._step_fn = jax.jit(lambda s, a: _step_observed(task, s, a))
        self._reset_done_fn = jax.jit(lambda s, d, k: _reset_done(task, num_envs, s, d, k))
        self._device = torch.device(device) if device is not None else None
        self.reset(key)
        self.diverged = torch.zeros((), dtype=torch.int64, device=self.device)
        """Transitions dropped so far because the physics diverged."""

    def reset(self, key: jax.Array) -> None:
        """Start every env afresh from states drawn with ``key`` (the collector's key becomes ``key``'s
        successor); step counters and running returns start from zero. Reuses the compiled reset."""
        self.key, key_reset = jax.random.split(key)
        state, obs = self._reset_fn(key_reset)
        # Committed to the device like every later state (those come back from arrays handed over by
        # DLPack), so the jitted functions always see one signature.
        self.state, obs = jax.device_put((state, obs), jax.devices()[0])
        self.device = self._device if self._device is not None else bridge.to_torch(obs).device
        self.obs = self._to_torch(obs)  # (num_envs, obs_dim)
        self.steps = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        self.episode_return = torch.zeros(self.num_envs, dtype=torch.float32, device=self.device)

    def _to_torch(self, x: jax.Array) -> Tensor:
        return bridge.to_torch(x).to(self.device)

    def state_dict(self) -> dict[str, Any]:
        """Everything ``collect`` continues from, as CPU tensors: the leaves of the batched task state, the
        JAX key, the current observations, step counters, running returns and the divergence count.
        Reads the device back: call it at checkpoint time, not inside the loop."""
        typed = jnp.issubdtype(self.key.dtype, jax.dtypes.prng_key)
        key = jax.random.key_data(self.key) if typed else self.key
        return {
            "state": [torch.from_numpy(np.array(x)) for x in jax.tree_util.tree_leaves(self.state)],
            "key": torch.from_numpy(np.array(key).astype(np.int64)), "typed_key": typed,
            "obs": self.obs.cpu().clone(), "steps": self.steps.cpu().clone(),
            "episode_return": self.episode_return.cpu().clone(), "diverged": self.diverged.cpu().clone(),
        }

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue from what ``state_dict`` saved (same task and ``num_envs``); the compiled functions are
        reused, since the restored state has the same structure, shapes and dtypes."""
        leaves, treedef = jax.tree_util.tree_flatten(self.state)
        if len(saved["state"]) != len(leaves):
            raise ValueError(f"Collector.load_state_dict: {len(saved['state'])} saved state leaves, the task's "
                             f"state has {len(leaves)}")
        restored = []
        for now, t in zip(leaves, saved["state"]):
            x = jnp.asarray(t.numpy(), dtype=now.dtype)
            if x.shape != now.shape:
                raise ValueError(f"Collector.load_state_dict: a saved state leaf has shape {x.shape}, the "
                                 f"task's has {now.shape}")
            restored.append(x)
        self.state = jax.device_put(jax.tree_util.tree_unflatten(treedef, restored), jax.devices()[0])
        key = jnp.asarray(saved["key"].numpy().astype(np.uint32))
        self.key = jax.random.wrap_key_data(key) if saved["typed_key"] else key
        self.obs = saved["obs"].to(self.device)
        self.steps = saved["steps"].to(self.device)
        self.episode_return = saved["episode_return"].to(self.device)
        self.diverged = saved["diverged"].to(self.device)

    def collect(self, policy: Policy) -> dict[str, Tensor]:
        """Step every env once with ``policy`` (raw observations -> actions, torch) and return the batch,
        all (num_envs, ...) tensors on the device: obs, action, reward, next_obs, terminated, truncated,
        keep (false for diverged transitions, which must not be stored), done (the env was reset), and for
        envs whose episode just finished normally (``episode_done``) its ``episode_return`` and
        ``episode_length`` (zero elsewhere)."""
        self.key, key_reset = jax.random.split(self.key)
        obs = self.obs
        action = policy(obs).detach().to(torch.float32)
        next_state, next_obs_j, finite_j = self._step_fn(self.state, bridge.to_jax(action))
        next_obs = self._to_torch(next_obs_j)
        keep = self._to_torch(finite_j)
        # Diverged rows are zeroed before the reward sees them, so NaN cannot leak into reward statistics.
        safe_next_obs = torch.where(keep[:, None], next_obs, torch.zeros_like(next_obs))
        reward, terminated = self.task.reward(obs, action, safe_next_obs)
        reward = torch.where(keep, reward.to(torch.float32), torch.zeros_like(reward, dtype=torch.float32))
        terminated = terminated.to(torch.bool) & keep

        steps = self.steps + 1
        truncated = (steps >= self.episode_length) & keep
        episode_done = terminated | truncated
        done = episode_done | ~keep
        episode_return = self.episode_return + reward
        self.state, new_obs = self._reset_done_fn(next_state, bridge.to_jax(done), key_reset)
        self.obs = self._to_torch(new_obs)
        self.steps = torch.where(done, torch.zeros_like(steps), steps)
        self.episode_return = torch.where(done, torch.zeros_like(episode_return), episode_return)
        self.diverged += (~keep).sum()
        return {
            "obs": obs, "action": action, "reward": reward, "next_obs": safe_next_obs,
            "terminated": terminated, "truncated": truncated, "keep": keep, "done": done,
            "episode_done": episode_done,
            "episode_return": torch.where(episode_done, episode_return, torch.zeros_like(episode_return)),
            "episode_length": torch.where(episode_done, steps, torch.zeros_like(steps)),
        }


def uniform_policy(low: np.ndarray, high: np.ndarray, device: torch.device | str | None = None) -> Policy:
    """A policy drawing actions uniformly in the box [low, high] (torch's global generator)."""
    lo = torch.as_tensor(low, dtype=torch.float32, device=device)
    hi = torch.as_tensor(high, dtype=torch.float32, device=device)

    def policy(obs: Tensor) -> Tensor:
        return lo + (hi - lo) * torch.rand(obs.shape[0], lo.shape[0], device=lo.device)

    return policy


# --------------------------------------------------------------------------------------------------------
# Training loop
# --------------------------------------------------------------------------------------------------------


class _EpisodeStats:
    """Sums over finished episodes since the last report, kept on the device."""

    def __init__(self, device: torch.device):
        self.sums = torch.zeros(3, dtype=torch.float64, device=device)  # return, length, episodes

    def add(self, batch: dict[str, Tensor]) -> None:
        self.sums += torch.stack([batch["episode_return"].sum(), batch["episode_length"].sum(),
                                  batch["episode_done"].sum()]).to(torch.float64)

    def take(self) -> Tensor:
        """The sums so far (3,), and start again from zero."""
        sums = self.sums.clone()
        self.sums.zero_()
        return sums


def train(
    task: Task,
    config: SACConfig,
    total_env_steps: int,
    num_envs: int,
    episode_length: int,
    device: torch.device | str | None = None,
    progress: bool = True,
    log_every: int = 10_000,
    callback: Callable[[dict[str, float], SAC], bool | None] | None = None,
) -> tuple[SAC, list[dict[str, float]]]:
    """Train SAC on ``task`` with ``num_envs`` parallel envs for ``total_env_steps`` transitions.

    Each iteration collects one transition per env (uniform random actions until ``learning_starts``
    transitions are in), advances the observation normaliser on the collected observations, stores the
    batch, then runs ``updates_per_step`` gradient updates on average. Every ``log_every`` transitions (and
    at the end) the host reads the statistics back once and appends a record to the history: env_steps,
    updates, episode_return and episode_length (means over episodes finished since the last record, NaN
    if none), episodes, diverged, the last update's losses, wall time and steps per second. ``callback``
    gets each record and the learner; returning True stops training. ``device`` is where torch learns:
    by default the GPU when JAX simulates on one, else the CPU. Torch is seeded here, from ``config.seed``.
    """
    from tqdm import tqdm

    if total_env_steps < 1 or num_envs < 1:
        raise ValueError(f"train: total_env_steps and num_envs must be >= 1, got {total_env_steps}, {num_envs}")
    platform = jax.devices()[0].platform
    device = torch.device(device or ("cuda" if platform == "gpu" and torch.cuda.is_available() else "cpu"))
    torch.manual_seed(config.seed)
    generator = torch.Generator(device=device).manual_seed(config.seed)
    sac = SAC(task.obs_dim, task.action_dim, task.action_low, task.action_high, config, device)
    update = learner_update(sac)
    buffer = ReplayBuffer(min(config.buffer_size, max(total_env_steps, num_envs)), task.obs_dim,
                          task.action_dim, device)
    collector = Collector(task, num_envs, episode_length, jax.random.key(config.seed), device)
    random_policy = uniform_policy(task.action_low, task.action_high, device)
    episodes = _EpisodeStats(device)

    history: list[dict[str, float]] = []
    losses: dict[str, Tensor] = {}
    env_steps, updates, next_log = 0, 0, log_every
    update_budget = 0.0
    start = time.perf_counter()
    bar = tqdm(total=total_env_steps, desc="SAC", unit="step", disable=not progress)
    while env_steps < total_env_steps:
        learning = buffer.offered >= config.learning_starts
        batch = collector.collect(sac.act if learning else random_policy)
        sac.obs_norm.update(batch["obs"])
        buffer.add(batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["terminated"],
                   keep=batch["keep"])
        episodes.add(batch)
        env_steps += num_envs
        bar.update(num_envs)

        if buffer.offered >= config.learning_starts:
            update_budget += config.updates_per_step
            while update_budget >= 1.0:
                losses = update(buffer.sample(config.batch_size, generator))
                update_budget -= 1.0
                updates += 1

        if env_steps >= next_log or env_steps >= total_env_steps:
            next_log += log_every
            record = _record(env_steps, updates, episodes, collector, losses, time.perf_counter() - start)
            history.append(record)
            bar.set_postfix(ret=f"{record['episode_return']:.3g}", q=f"{record.get('q', math.nan):.3g}")
            if callback is not None and callback(record, sac):
                break
    bar.close()
    return sac, history


def _record(env_steps: int, updates: int, episodes: _EpisodeStats, collector: Collector,
            losses: dict[str, Tensor], elapsed: float) -> dict[str, float]:
    """One history entry; the only place the training loop reads values back from the device (once)."""
    names = list(losses)
    values = torch.cat([episodes.take(), collector.diverged.reshape(1).to(torch.float64),
                        torch.stack([losses[n].to(torch.float64) for n in names]) if names else
                        torch.zeros(0, dtype=torch.float64, device=collector.device)]).tolist()
    sum_return, sum_length, count, diverged = values[:4]
    record: dict[str, float] = {
        "env_steps": env_steps, "updates": updates,
        "episode_return": sum_return / count if count else math.nan,
        "episode_length": sum_length / count if count else math.nan,
        "episodes": int(count), "diverged": int(diverged),
    }
    record.update(zip(names, values[4:]))
    record["time_s"] = elapsed
    record["steps_per_s"] = env_steps / max(elapsed, 1e-9)
    return record


def evaluate(collector: Collector, policy: Policy, key: jax.Array) -> Tensor:
    """() mean return of the episodes that the collector's envs finish within ``episode_length`` steps of
    ``policy`` after a fresh reset with ``key`` (every env finishes at least one; an env that terminates
    early starts another). Keep one collector for evaluation: it compiles once and is reused."""
    collector.reset(key)
    total = torch.zeros((), dtype=torch.float64, device=collector.device)
    count = torch.zeros((), dtype=torch.float64, device=collector.device)
    for _ in range(collector.episode_length):
        batch = collector.collect(policy)
        total += batch["episode_return"].sum()
        count += batch["episode_done"].sum()
    return total / count.clamp(min=1.0)
