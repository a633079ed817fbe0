"""A full-covariance Gaussian and a mixture of full-covariance Gaussians, trained by gradient ascent on
the likelihood like every other model (so they share ``fit`` and warm starts)."""

from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn.functional as F
from torch import nn

from chronogem.density.base import DensityModel


def _cholesky_factor(raw: torch.Tensor) -> torch.Tensor:
    """A lower-triangular factor with a positive diagonal from an unconstrained (..., d, d) tensor."""
    lower = torch.tril(raw, diagonal=-1)
    diag = F.softplus(torch.diagonal(raw, dim1=-2, dim2=-1)) + 1e-4
    return lower + torch.diag_embed(diag)


def _mvn_log_prob(z: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """log N(z; mean, L L^T) for z (b, d) against components mean (k, d), chol (k, d, d): (b, k)."""
    diff = (z[:, None, :] - mean[None]).unsqueeze(-1)  # (b, k, d, 1)
    sol = torch.linalg.solve_triangular(chol[None].expand(z.shape[0], -1, -1, -1), diff, upper=False)
    maha = (sol.squeeze(-1) ** 2).sum(-1)
    logdet = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    d = z.shape[-1]
    return -0.5 * maha - logdet[None] - 0.5 * d * math.log(2 * math.pi)


@dataclasses.dataclass(frozen=True)
class GaussianConfig:
    """A single multivariate Gaussian (the paper's selected configuration as defaults)."""

    lr: float = 1e-4
    """Adam learning rate."""

    batch_size: int = 128
    """Minibatch size."""


class Gaussian(DensityModel):
    """Multivariate normal with a learned mean and full covariance (Cholesky parametrised)."""

    name = "gaussian"

    def __init__(self, dim: int, config: GaussianConfig = GaussianConfig()):
        super().__init__(dim, config)
        self.mean = nn.Parameter(torch.zeros(dim))
        # softplus(0.5413) = 1: the model starts as the standard normal of the standardised data.
        self.chol_raw = nn.Parameter(torch.eye(dim) * 0.5413)

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        return _mvn_log_prob(z, self.mean[None], _cholesky_factor(self.chol_raw)[None])[:, 0]

    def _sample(self, n: int) -> torch.Tensor:
        eps = torch.randn(n, self.dim, device=self.mean.device)
        return self.mean + eps @ _cholesky_factor(self.chol_raw).T


@dataclasses.dataclass(frozen=True)
class MixtureConfig:
    """A mixture of full-covariance Gaussians (the paper's selected configuration as defaults)."""

    num_mixtures: int = 30
    """Number of components."""

    lr: float = 1e-3
    """Adam learning rate."""

    batch_size: int = 128
    """Minibatch size."""


class Mixture(DensityModel):
    """Mixture of ``num_mixtures`` Gaussians with learned weights, means and full covariances."""

    name = "mixture"

    def __init__(self, dim: int, config: MixtureConfig = MixtureConfig()):
        super().__init__(dim, config)
        k = config.num_mixtures
        if k < 1:
            raise ValueError("mixture: num_mixtures must be >= 1")
        self.logits = nn.Parameter(torch.zeros(k))
        # Means spread over the standardised data's bulk so components do not start identical.
        self.means = nn.Parameter(torch.randn(k, dim))
        self.chol_raw = nn.Parameter(torch.eye(dim).repeat(k, 1, 1) * 0.5413)

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        comp = _mvn_log_prob(z, self.means, _cholesky_factor(self.chol_raw))
        return torch.logsumexp(comp + F.log_softmax(self.logits, -1)[None], dim=-1)

    def _sample(self, n: int) -> torch.Tensor:
        idx = torch.multinomial(F.softmax(self.logits, -1), n, replacement=True)
        eps = torch.randn(n, self.dim, 1, device=self.means.device)
        return self.means[idx] + (_cholesky_factor(self.chol_raw)[idx] @ eps).squeeze(-1)
