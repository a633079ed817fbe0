"""Autoregressive density models with mixture-of-Gaussian conditionals: RNADE and MADE.

Both factorise p(z) = prod_d p(z_d | z_<d) with each conditional a mixture of Gaussians. RNADE shares
one hidden layer across dimensions (a_d = c + W_<d z_<d), so all conditionals cost one cumulative sum;
MADE is a masked feed-forward network, trained over several input orderings ("masks"), whose density is
the average of the orderings' densities.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from chronogem import validate
from chronogem.density.base import DensityModel

_LOG_2PI = math.log(2 * math.pi)


def _mixture_log_prob(z: torch.Tensor, logits: torch.Tensor, mu: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """Sum over dims of log sum_m pi_m N(z_d; mu_m, sigma_m); z (b, d), the rest (b, d, m). Returns (b,)."""
    log_sigma = log_sigma.clamp(-7.0, 7.0)
    comp = -0.5 * ((z[..., None] - mu) * torch.exp(-log_sigma)) ** 2 - log_sigma - 0.5 * _LOG_2PI
    return torch.logsumexp(comp + F.log_softmax(logits, -1), -1).sum(-1)


def _mixture_sample(logits: torch.Tensor, mu: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """One draw per row from (b, m) mixture parameters: (b,)."""
    idx = torch.multinomial(F.softmax(logits, -1), 1).squeeze(-1)
    pick = lambda t: t.gather(-1, idx[:, None]).squeeze(-1)  # noqa: E731
    return pick(mu) + torch.exp(pick(log_sigma.clamp(-7.0, 7.0))) * torch.randn_like(pick(mu))


@dataclasses.dataclass(frozen=True)
class RNADEConfig:
    """RNADE (Uria et al. 2013), defaults from the paper's selected configuration."""

    num_mixtures: int = 20
    """Gaussian components per conditional (>= 1)."""

    hidden_features: int = 50
    """Width of the shared hidden layer (>= 1)."""

    lr: float = 1e-4
    """Adam learning rate (> 0)."""

    batch_size: int = 32
    """Minibatch size (>= 1)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_mixtures", "hidden_features", "batch_size")
        validate.positive(self, "lr")


class RNADE(DensityModel):
    """Real-valued neural autoregressive density estimator with mixture-of-Gaussian conditionals."""

    name = "rnade"

    def __init__(self, dim: int, config: RNADEConfig = RNADEConfig()):
        super().__init__(dim, config)
        h, m = config.hidden_features, config.num_mixtures
        self.W = nn.Parameter(torch.randn(dim, h) / math.sqrt(max(dim, 1)))
        self.c = nn.Parameter(torch.zeros(h))
        self.rho = nn.Parameter(torch.ones(dim))  # per-dimension activation scale of the paper
        self.V = nn.Parameter(torch.randn(dim, h, 3 * m) * 0.01)  # -> (logits, mu, log_sigma) per dim
        self.b = nn.Parameter(torch.zeros(dim, 3 * m))
        with torch.no_grad():  # start with components spread over [-2, 2]
            self.b[:, m : 2 * m] = torch.linspace(-2, 2, m)

    def _params(self, hidden: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = torch.einsum("bdh,dhk->bdk", hidden, self.V) + self.b
        return out.chunk(3, dim=-1)

    def _hidden(self, z: torch.Tensor) -> torch.Tensor:
        contrib = z[:, :, None] * self.W[None]  # (b, d, h)
        a = self.c + torch.cumsum(contrib, dim=1) - contrib  # exclusive prefix sum: only z_<d feeds dim d
        return torch.sigmoid(self.rho[None, :, None] * a)

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        return _mixture_log_prob(z, *self._params(self._hidden(z)))

    def _sample(self, n: int) -> torch.Tensor:
        z = torch.zeros(n, self.dim, device=self.W.device)
        for d in range(self.dim):
            logits, mu, log_sigma = self._params(self._hidden(z))
            z[:, d] = _mixture_sample(logits[:, d], mu[:, d], log_sigma[:, d])
        return z


@dataclasses.dataclass(frozen=True)
class MADEConfig:
    """MADE with mixture-of-Gaussian outputs, defaults from the paper's selected configuration."""

    num_masks: int = 2
    """Number of input orderings (masks) trained and averaged (>= 1)."""

    num_mixtures: int = 8
    """Gaussian components per conditional (>= 1)."""

    num_hidden_layers: int = 2
    """Masked hidden layers (>= 1)."""

    hidden_features: int = 50
    """Width of each hidden layer (>= 1)."""

    lr: float = 5e-4
    """Adam learning rate (> 0)."""

    batch_size: int = 32
    """Minibatch size (>= 1)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_masks", "num_mixtures", "num_hidden_layers", "hidden_features",
                                  "batch_size")
        validate.positive(self, "lr")


class _MaskedLinear(nn.Linear):
    def __init__(self, n_in: int, n_out: int, num_masks: int):
        super().__init__(n_in, n_out)
        self.register_buffer("masks", torch.ones(num_masks, n_out, n_in))

    def forward(self, x: torch.Tensor, mask_index: int) -> torch.Tensor:  # type: ignore[override]
        return F.linear(x, self.weight * self.masks[mask_index], self.bias)


class MADE(DensityModel):
    """Masked autoencoder for density estimation with mixture-of-Gaussian conditionals, over
    ``num_masks`` orderings (the first is the natural order; the others are fixed random permutations)."""

    name = "made"

    def __init__(self, dim: int, config: MADEConfig = MADEConfig()):
        super().__init__(dim, config)
        k, h, m = config.num_masks, config.hidden_features, config.num_mixtures
        sizes = [dim] + [h] * config.num_hidden_layers
        self.hidden = nn.ModuleList(_MaskedLinear(a, b, k) for a, b in zip(sizes[:-1], sizes[1:]))
        self.out = _MaskedLinear(h, dim * 3 * m, k)
        self.register_buffer("orders", torch.zeros(k, dim, dtype=torch.long))
        rng = np.random.default_rng(0)  # masks are part of the architecture: fixed, saved with the model
        for i in range(k):
            order = np.arange(dim) if i == 0 else rng.permutation(dim)
            self.orders[i] = torch.as_tensor(order)
            self._build_masks(i, order, rng)
        self._train_mask = 0

    def _build_masks(self, i: int, order: np.ndarray, rng: np.random.Generator) -> None:
        dim, m = self.dim, self.config.num_mixtures
        degree_in = np.empty(dim, int)
        degree_in[order] = np.arange(dim)  # degree = position of the input in the ordering
        degrees = [degree_in]
        for layer in self.hidden:
            low = min(int(degrees[-1].min()), dim - 2) if dim > 1 else 0
            degrees.append(rng.integers(low, max(dim - 1, low + 1), size=layer.out_features))
        for layer, d_in, d_out in zip(self.hidden, degrees[:-1], degrees[1:]):
            layer.masks[i] = torch.as_tensor((d_out[:, None] >= d_in[None, :]).astype(np.float32))
        d_out = np.repeat(degree_in, 3 * m)  # output block of input j sees hidden units of degree < deg(j)
        self.out.masks[i] = torch.as_tensor((d_out[:, None] > degrees[-1][None, :]).astype(np.float32))

    def _params(self, z: torch.Tensor, i: int) -> tuple[torch.Tensor, ...]:
        h = z
        for layer in self.hidden:
            h = F.relu(layer(h, i))
        out = self.out(h, i).view(z.shape[0], self.dim, 3 * self.config.num_mixtures)
        return out.chunk(3, dim=-1)

    def _log_prob_mask(self, z: torch.Tensor, i: int) -> torch.Tensor:
        return _mixture_log_prob(z, *self._params(z, i))

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        if self.training:  # order-agnostic training: one ordering per minibatch, in turn
            i = self._train_mask
            self._train_mask = (self._train_mask + 1) % self.config.num_masks
            return self._log_prob_mask(z, i)
        k = self.config.num_masks
        per_mask = torch.stack([self._log_prob_mask(z, i) for i in range(k)], -1)
        return torch.logsumexp(per_mask, -1) - math.log(k)

    def _sample(self, n: int) -> torch.Tensor:
        i = int(torch.randint(self.config.num_masks, ()).item())
        z = torch.zeros(n, self.dim, device=self.loc.device)
        for d in self.orders[i].tolist():
            logits, mu, log_sigma = self._params(z, i)
            z[:, d] = _mixture_sample(logits[:, d], mu[:, d], log_sigma[:, d])
        return z
