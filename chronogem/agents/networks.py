"""The networks of SAC: the running observation normaliser, optional random Fourier features of the
normalised observation, the tanh-squashed Gaussian actor and the twin critics evaluated as one stacked MLP."""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor, nn

# Bounds of the policy's log standard deviation: below -5 the policy is deterministic for every purpose
# and the log-density explodes; above 2 the tanh squashing turns it into a bang-bang policy.
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


class RunningNorm(nn.Module):
    """Running per-coordinate mean and variance of a stream of observations, and the clipped
    standardisation they define.

    Statistics are float64 buffers (saved with the module) merged batch by batch with Chan et al.'s
    parallel update, so they stay exact over billions of samples; ``update`` runs on the device without
    host synchronisation. Before the first update the map is the identity (mean 0, variance 1).

    ``tie`` (dim,) says, for each column, whose statistics standardise it (default: its own). A goal-
    conditioned learner ties the goal's columns to the observation's, so that one affine map applies to
    both and an observation equal to its goal stays equal to it after standardisation. The statistics of
    every column are still kept (a tied column's own are unused).
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8, tie: tuple[int, ...] | None = None):
        super().__init__()
        if dim < 1:
            raise ValueError(f"RunningNorm: dim must be >= 1, got {dim}")
        if tie is not None and (len(tie) != dim or not all(isinstance(t, int) and 0 <= t < dim for t in tie)):
            raise ValueError(f"RunningNorm: tie must be {dim} column indices in [0, {dim}), got {tie}")
        self.dim = dim
        self.clip = float(clip)
        self.eps = float(eps)
        self.tie = tuple(tie) if tie is not None else None
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        # Not saved with the statistics: the tie is part of how the owner builds the normaliser.
        self.register_buffer("_tie", torch.tensor(self.tie if tie is not None else range(dim), dtype=torch.int64),
                             persistent=False)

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
        mean, var = (self.mean, self.var) if self.tie is None else (self.mean[self._tie], self.var[self._tie])
        z = (x - mean.to(x.dtype)) * torch.rsqrt(var.to(x.dtype) + self.eps)
        return z.clamp(-self.clip, self.clip)


# --------------------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------------------


class FourierFeatures(nn.Module):
    """x (..., dim) -> [x, sin(2 pi x B), cos(2 pi x B)] (..., dim + 2 num), B (dim, num) drawn once from
    N(0, scale^2) (Tancik et al. 2020, "Fourier features let networks learn high frequency functions").

    A ReLU network of its raw inputs is slow to learn functions that change sharply with them (its spectral
    bias): in the maze, whether a move is refused changes within a unit of a wall's face, a hundredth of the
    square. The features hand it frequencies up to about ``3 * scale`` cycles per (standardised) unit; ``x``
    itself stays, for the smooth part. B is a saved buffer, drawn from a generator of fixed seed, so that the
    actor and the critics of one learner see the same features.
    """

    SEED = 0x5EED

    def __init__(self, dim: int, num: int, scale: float):
        super().__init__()
        if dim < 1 or num < 1 or not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"FourierFeatures: need dim >= 1, num >= 1 and a finite scale > 0, got {dim}, {num}, "
                             f"{scale}")
        self.dim, self.num, self.scale = dim, num, float(scale)
        generator = torch.Generator().manual_seed(self.SEED)
        self.register_buffer("B", torch.randn(dim, num, generator=generator) * self.scale)

    @property
    def out_dim(self) -> int:
        return self.dim + 2 * self.num

    def forward(self, x: Tensor) -> Tensor:
        angle = (2.0 * math.pi) * (x @ self.B.to(x.dtype))
        return torch.cat([x, torch.sin(angle), torch.cos(angle)], dim=-1)


Fourier = tuple[int, float]
"""(num, scale) of a ``FourierFeatures`` input layer."""


def input_layer(obs_dim: int, fourier: Fourier | None) -> tuple[nn.Module, int]:
    """What the networks put before their first linear layer (Fourier features, or nothing) and its width."""
    if fourier is None:
        return nn.Identity(), obs_dim
    features = FourierFeatures(obs_dim, *fourier)
    return features, features.out_dim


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
    normalised: ``SAC`` does that), through ``fourier`` features if given.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], low: Tensor, high: Tensor,
                 fourier: Fourier | None = None):
        super().__init__()
        low = torch.as_tensor(low, dtype=torch.float32).reshape(action_dim)
        high = torch.as_tensor(high, dtype=torch.float32).reshape(action_dim)
        if not bool(torch.all(high > low)):
            raise ValueError(f"Actor: action bounds need high > low, got low={low.tolist()} high={high.tolist()}")
        self.obs_dim, self.action_dim, self.fourier = obs_dim, action_dim, fourier
        self.features, width = input_layer(obs_dim, fourier)
        self.net = mlp(width, hidden, 2 * action_dim)
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("center", (high + low) / 2)

    def _mean_log_std(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        # .float(): under bf16 autocast the products are bf16; the squashing and log-density stay float32.
        mean, raw = self.net(self.features(obs)).float().chunk(2, dim=-1)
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
    stacked MLP (a batched matmul per layer instead of two kernels), with independent weights. The
    observation goes through ``fourier`` features if given (the action does not)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], fourier: Fourier | None = None):
        super().__init__()
        self.features, width = input_layer(obs_dim, fourier)
        layers: list[nn.Module] = []
        in_dim = width + action_dim
        for width in hidden:
            layers += [_StackedLinear(2, in_dim, width), nn.ReLU()]
            in_dim = width
        layers.append(_StackedLinear(2, in_dim, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """(batch,) Q1 and (batch,) Q2 of observations (batch, obs_dim) and actions (batch, action_dim)."""
        x = torch.cat([self.features(obs), action], dim=-1)
        q = self.net(x.expand(2, *x.shape)).float().squeeze(-1)  # (2, batch), float32 under autocast too
        return q[0], q[1]

