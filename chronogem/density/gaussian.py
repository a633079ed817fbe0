"""A full-covariance Gaussian and a mixture of full-covariance Gaussians.

Both have a maximum-likelihood fit of their own, which ``density.fit`` uses by default (``solver="exact"``):
the Gaussian's in closed form (the mean and covariance of the data), the mixture's by EM. Trained by Adam
minibatches instead (``solver="adam"``, as the paper trained them and as every other model is), they end
several nats short of those fits at the paper's learning rates (issue 19 measured 4 nats for the Gaussian
and 5.7 for an 8-component mixture on hopper's goals), so a comparison of models would rank their
optimisers, not their capacity. Both keep the Adam path (``fit_step``) for online use such as SMM's.
"""

from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn.functional as F
from torch import nn

from chronogem.density.base import DensityModel, Reduce

SOLVERS = ("exact", "adam")

# softplus(diag) + _MIN_DIAG is a Cholesky factor's diagonal (_cholesky_factor).
_MIN_DIAG = 1e-4

# Elements of one chunk's (components, dim, rows) intermediate in EM (float32: 64 MiB), which bounds memory
# for any number of rows.
_EM_CHUNK_ELEMENTS = 2**24


def _cholesky_factor(raw: torch.Tensor) -> torch.Tensor:
    """A lower-triangular factor with a positive diagonal from an unconstrained (..., d, d) tensor."""
    lower = torch.tril(raw, diagonal=-1)
    diag = F.softplus(torch.diagonal(raw, dim1=-2, dim2=-1)) + _MIN_DIAG
    return lower + torch.diag_embed(diag)


def _cholesky_raw(chol: torch.Tensor) -> torch.Tensor:
    """The unconstrained tensor whose ``_cholesky_factor`` is ``chol`` (..., d, d), lower-triangular with a
    diagonal above _MIN_DIAG (a covariance floored at ``covariance_floor`` >= 1e-6 gives at least 1e-3)."""
    y = (torch.diagonal(chol, dim1=-2, dim2=-1) - _MIN_DIAG).clamp(min=1e-7)
    inverse_softplus = y + torch.log(-torch.expm1(-y))  # stable for small and large y
    return torch.tril(chol, diagonal=-1) + torch.diag_embed(inverse_softplus)


def _mvn_log_prob(z: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """log N(z; mean, L L^T) for z (b, d) against components mean (k, d), chol (k, d, d): (b, k). One
    triangular solve per component with the b rows as right-hand sides: memory (k, d, b), not the
    (b, k, d, d) of a broadcast solve."""
    diff = (z[None, :, :] - mean[:, None, :]).transpose(1, 2)  # (k, d, b)
    sol = torch.linalg.solve_triangular(chol, diff, upper=False)  # (k, d, b)
    maha = (sol**2).sum(1).T  # (b, k)
    logdet = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)  # (k,)
    d = z.shape[-1]
    return -0.5 * maha - logdet[None] - 0.5 * d * math.log(2 * math.pi)


def _check_solver(name: str, solver: str) -> None:
    if solver not in SOLVERS:
        raise ValueError(f"{name}: solver must be one of {SOLVERS}, got {solver!r}")


def _floored_cholesky(cov: torch.Tensor, floor: float) -> torch.Tensor:
    """Cholesky factor (..., d, d) of ``cov`` + floor * I, computed in float64 (a covariance of
    standardised data floored at 1e-6 is positive definite there); no host synchronisation."""
    eye = torch.eye(cov.shape[-1], dtype=torch.float64, device=cov.device)
    return torch.linalg.cholesky_ex(cov.to(torch.float64) + floor * eye).L


@dataclasses.dataclass(frozen=True)
class GaussianConfig:
    """A single multivariate Gaussian (the paper's Adam settings as defaults for ``solver="adam"``)."""

    solver: str = "exact"
    """How ``density.fit`` fits it: "exact" (the closed-form maximum-likelihood fit, the data's mean and
    covariance; epochs, lr and minibatches are then unused) or "adam" (minibatch Adam like every model)."""

    covariance_floor: float = 1e-6
    """Added to the diagonal of the exact fit's covariance, in standardised coordinates (each coordinate of
    unit variance), so a singular covariance (collinear or constant coordinates) still has a finite
    density: there such a direction's standard deviation is 1e-3 of the coordinates' (scikit-learn's
    GaussianMixture uses the same 1e-6, its reg_covar)."""

    lr: float = 1e-4
    """Adam learning rate (``solver="adam"`` and ``fit_step``)."""

    batch_size: int = 128
    """Minibatch size (``solver="adam"``)."""


class _Solved(DensityModel):
    """A model whose config chooses between its own maximum-likelihood solver (``solver="exact"``) and
    ``density.fit``'s minibatch Adam."""

    @property
    def fits_exactly(self) -> bool:
        return self.config.solver == "exact"


class Gaussian(_Solved):
    """Multivariate normal with a learned mean and full covariance (Cholesky parametrised)."""

    name = "gaussian"

    def __init__(self, dim: int, config: GaussianConfig = GaussianConfig()):
        super().__init__(dim, config)
        _check_solver(self.name, config.solver)
        self.mean = nn.Parameter(torch.zeros(dim))
        # softplus(0.5413) = 1: the model starts as the standard normal of the standardised data.
        self.chol_raw = nn.Parameter(torch.eye(dim) * 0.5413)

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        return _mvn_log_prob(z, self.mean[None], _cholesky_factor(self.chol_raw)[None])[:, 0]

    def _sample(self, n: int) -> torch.Tensor:
        eps = torch.randn(n, self.dim, device=self.mean.device)
        return self.mean + eps @ _cholesky_factor(self.chol_raw).T

    @torch.no_grad()
    def fit_exactly(self, z: torch.Tensor, weights: torch.Tensor, reduce: Reduce | None = None,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """The closed-form maximum-likelihood fit: the weighted mean and (1/n) covariance of ``z`` (n, dim),
        floored (``covariance_floor``), from sums in float64. With ``reduce`` the sums are every
        process's, in one collective. Returns (1,): the mean negative log-likelihood of the rows under the
        fit, 0.5 (d log 2 pi + log det C + tr(C^-1 S)) with S the unfloored covariance."""
        d = self.dim
        z64, w64 = z.to(torch.float64), weights.to(torch.float64)
        sums = torch.cat([w64.sum()[None], w64 @ z64, ((w64[:, None] * z64).T @ z64).reshape(-1)])
        if reduce is not None:
            sums = reduce(sums)
        count = sums[0].clamp(min=1.0)
        mean = sums[1 : 1 + d] / count
        cov = sums[1 + d :].reshape(d, d) / count - mean[:, None] * mean[None, :]
        chol = _floored_cholesky(cov, self.config.covariance_floor)
        self.mean.copy_(mean.to(self.mean.dtype))
        self.chol_raw.copy_(_cholesky_raw(chol).to(self.chol_raw.dtype))
        logdet = 2.0 * torch.log(torch.diagonal(chol)).sum()
        trace = torch.cholesky_solve(cov, chol).diagonal().sum()
        return (0.5 * (d * math.log(2 * math.pi) + logdet + trace))[None].to(z.dtype)


@dataclasses.dataclass(frozen=True)
class MixtureConfig:
    """A mixture of full-covariance Gaussians (the paper's Adam settings as defaults for
    ``solver="adam"``)."""

    num_mixtures: int = 30
    """Number of components."""

    solver: str = "exact"
    """How ``density.fit`` fits it: "exact" (EM from a k-means++ seeding, ``em_iterations`` iterations;
    epochs, lr and minibatches are then unused) or "adam" (minibatch Adam like every model)."""

    em_iterations: int = 100
    """EM iterations of one exact fit. A fixed count, so the fit never waits on the host to test
    convergence; EM's likelihood rises at every iteration (the fit's losses record it)."""

    covariance_floor: float = 1e-6
    """Added to the diagonal of each component's covariance at every EM step, in standardised coordinates
    (scikit-learn's reg_covar default): it keeps a component that collapses onto a few points or onto a
    flat direction at a finite density, a standard deviation of at least 1e-3 of the data's."""

    lr: float = 1e-3
    """Adam learning rate (``solver="adam"`` and ``fit_step``)."""

    batch_size: int = 128
    """Minibatch size (``solver="adam"``)."""


SufficientStatistics = tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # float64 nk (k,), s1 (k, d), s2 (k, d, d)


def _sufficient_statistics(z: torch.Tensor, resp: torch.Tensor) -> SufficientStatistics:
    """The M step's sums over rows ``z`` (c, d) with responsibilities ``resp`` (c, k), in float64: per
    component the total responsibility, the weighted sum of rows and of their outer products."""
    z64, r64 = z.to(torch.float64), resp.to(torch.float64)
    c, k = r64.shape
    d = z64.shape[1]
    outer = ((r64[:, :, None] * z64[:, None, :]).reshape(c, k * d).T @ z64).reshape(k, d, d)
    return r64.sum(0), r64.T @ z64, outer


def _add(total: SufficientStatistics | None, part: SufficientStatistics) -> SufficientStatistics:
    return part if total is None else tuple(a + b for a, b in zip(total, part))


def _kmeans_plus_plus(z: torch.Tensor, weights: torch.Tensor, k: int, generator: torch.Generator | None) -> torch.Tensor:
    """k-means++ seeds (k, d) among the rows of ``z`` (n, d) with non-zero ``weights`` (n,): each next seed
    drawn with probability proportional to the squared distance to the nearest seed so far."""
    first = torch.multinomial(weights, 1, generator=generator)
    seeds = [z[first]]  # each (1, d)
    d2 = ((z - seeds[0]) ** 2).sum(1)
    for _ in range(1, k):
        # + tiny: if every valid row sits on a seed already, draw uniformly among them
        nxt = torch.multinomial(weights * (d2 + 1e-30), 1, generator=generator)
        seeds.append(z[nxt])
        d2 = torch.minimum(d2, ((z - seeds[-1]) ** 2).sum(1))
    return torch.cat(seeds)


class Mixture(_Solved):
    """Mixture of ``num_mixtures`` Gaussians with learned weights, means and full covariances."""

    name = "mixture"

    def __init__(self, dim: int, config: MixtureConfig = MixtureConfig()):
        super().__init__(dim, config)
        k = config.num_mixtures
        if k < 1:
            raise ValueError("mixture: num_mixtures must be >= 1")
        _check_solver(self.name, config.solver)
        if config.em_iterations < 1:
            raise ValueError(f"mixture: em_iterations must be >= 1, got {config.em_iterations}")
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

    @torch.no_grad()
    def fit_exactly(self, z: torch.Tensor, weights: torch.Tensor, reduce: Reduce | None = None,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """EM on ``z`` (n, dim) weighted by ``weights`` (n,): k-means++ seeds (drawn with ``generator``),
        each row given to its nearest seed, then ``em_iterations`` E and M steps; each component's
        covariance floored (``covariance_floor``); a component no row supports keeps its mean, a unit
        covariance and a weight of 1e-12. Sums of the M step in float64. Every fit starts afresh from its
        seeding (the previous parameters are not used). Returns (em_iterations,): the mean negative
        log-likelihood of the rows at the start of each iteration, non-increasing (EM's guarantee, up to
        rounding)."""
        if reduce is not None:
            raise ValueError("mixture: the EM fit does not run data-parallel (every process would need the same "
                             "k-means++ seeds); use solver='adam'")
        k, d = self.config.num_mixtures, self.dim
        chunk = max(1, _EM_CHUNK_ELEMENTS // (k * d))
        seeds = _kmeans_plus_plus(z, weights, k, generator)
        self.means.copy_(seeds)  # where a component with no rows stays
        stats = self._hard_statistics(z, weights, seeds, chunk)
        losses = []
        for _ in range(self.config.em_iterations):
            self._m_step(*stats)
            stats, nll = self._e_step(z, weights, chunk)
            losses.append(nll)
        self._m_step(*stats)
        return torch.stack(losses).to(z.dtype)

    def _hard_statistics(self, z: torch.Tensor, weights: torch.Tensor, seeds: torch.Tensor, chunk: int):
        """The M step's sums with each row given wholly to its nearest seed (k-means' assignment)."""
        k = seeds.shape[0]
        stats = None
        for start in range(0, z.shape[0], chunk):
            zc, wc = z[start : start + chunk], weights[start : start + chunk]
            nearest = torch.cdist(zc, seeds).argmin(1)
            resp = F.one_hot(nearest, k).to(zc.dtype) * wc[:, None]
            stats = _add(stats, _sufficient_statistics(zc, resp))
        return stats

    def _e_step(self, z: torch.Tensor, weights: torch.Tensor, chunk: int):
        """Responsibilities under the current parameters, folded into the M step's sums chunk by chunk;
        returns the sums and the weighted mean negative log-likelihood (0-d)."""
        chol = _cholesky_factor(self.chol_raw)
        log_weights = F.log_softmax(self.logits, -1)[None]
        stats, total = None, torch.zeros((), dtype=torch.float64, device=z.device)
        for start in range(0, z.shape[0], chunk):
            zc, wc = z[start : start + chunk], weights[start : start + chunk]
            joint = _mvn_log_prob(zc, self.means, chol) + log_weights  # (c, k)
            log_lik = torch.logsumexp(joint, -1)  # (c,)
            resp = torch.exp(joint - log_lik[:, None]) * wc[:, None]
            stats = _add(stats, _sufficient_statistics(zc, resp))
            total = total - (wc.to(torch.float64) * log_lik.to(torch.float64)).sum()
        return stats, total / weights.to(torch.float64).sum().clamp(min=1.0)

    def _m_step(self, nk: torch.Tensor, s1: torch.Tensor, s2: torch.Tensor) -> None:
        """Weights, means and floored covariances from the sums: nk (k,), s1 (k, d), s2 (k, d, d)."""
        d = self.dim
        alive = nk > 0  # (k,)
        safe = torch.where(alive, nk, torch.ones_like(nk))
        mean = s1 / safe[:, None]
        cov = s2 / safe[:, None, None] - mean[:, :, None] * mean[:, None, :]
        eye = torch.eye(d, dtype=cov.dtype, device=cov.device)
        cov = torch.where(alive[:, None, None], cov, eye)
        mean = torch.where(alive[:, None], mean, self.means.to(mean.dtype))
        chol = _floored_cholesky(cov, self.config.covariance_floor)
        share = (nk / nk.sum().clamp(min=1e-300)).clamp(min=1e-12)
        self.logits.copy_(torch.log(share).to(self.logits.dtype))
        self.means.copy_(mean.to(self.means.dtype))
        self.chol_raw.copy_(_cholesky_raw(chol).to(self.chol_raw.dtype))
