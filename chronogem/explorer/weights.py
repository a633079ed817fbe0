"""ChronoGEM's weight rule and importance resampling in log space, on the device: log-weights -beta *
log-density (beta tempered to keep the effective sample size, optionally capped), the numbers a step reads
back about them, and the draws (multinomial or systematic). No host synchronisation."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from chronogem.explorer.config import ExplorerConfig


def ess(logw: torch.Tensor) -> torch.Tensor:
    """Effective sample size (sum w)^2 / sum w^2 of weights exp(logw), computed in log space."""
    return torch.exp(2 * torch.logsumexp(logw, 0) - torch.logsumexp(2 * logw, 0))


def tempered_exponent(score: torch.Tensor, allowed: torch.Tensor, max_beta: float, min_ess_fraction: float,
                      iterations: int = 30) -> torch.Tensor:
    """The largest beta in [0, max_beta] with ESS(exp(beta * score)) >= min_ess_fraction * #allowed, by
    bisection on the device (ESS falls monotonically as beta grows); a 0-d tensor, no host sync.
    ``score`` is -inf where not allowed."""
    if not 0.0 < min_ess_fraction <= 1.0:
        raise ValueError(f"min_ess_fraction must be in (0, 1], got {min_ess_fraction}")
    target = min_ess_fraction * allowed.sum().to(score.dtype)
    finite = torch.where(allowed, score, torch.zeros_like(score))
    centred = torch.where(allowed, score - finite.max(), score)  # shift-invariant; avoids overflow
    lo = torch.zeros((), device=score.device, dtype=score.dtype)
    hi = torch.full((), float(max_beta), device=score.device, dtype=score.dtype)
    ok_hi = ess(hi * centred) >= target
    for _ in range(iterations):
        mid = (lo + hi) / 2
        good = ess(mid * centred) >= target
        lo = torch.where(good, mid, lo)
        hi = torch.where(good, hi, mid)
    return torch.where(ok_hi, torch.full_like(lo, float(max_beta)), lo)


def resample(logw: torch.Tensor, num: int, method: str, generator: torch.Generator | None = None) -> torch.Tensor:
    """``num`` indices drawn with probability proportional to exp(logw) (with replacement)."""
    probs = torch.softmax(logw, dim=0)
    if method == "multinomial":
        return torch.multinomial(probs, num, replacement=True, generator=generator)
    if method == "systematic":
        u = torch.rand((), device=logw.device, generator=generator)
        points = (torch.arange(num, device=logw.device, dtype=probs.dtype) + u) / num
        cdf = torch.cumsum(probs, 0)
        cdf = cdf / cdf[-1]
        return torch.searchsorted(cdf, points).clamp(max=logw.shape[0] - 1)
    raise ValueError(f"resampling must be 'multinomial' or 'systematic', got {method!r}")


def weight_exponent(log_prob: torch.Tensor, allowed: torch.Tensor, config: ExplorerConfig) -> torch.Tensor:
    """The exponent beta of this step's weights density^-beta: ``temperature``, or lower under adaptive
    tempering (``min_ess_fraction``). A 0-d tensor on the weights' device."""
    if config.min_ess_fraction is None:
        return torch.tensor(float(config.temperature), device=log_prob.device, dtype=log_prob.dtype)
    score = torch.where(allowed, -log_prob, torch.full_like(log_prob, -math.inf))
    return tempered_exponent(score, allowed, config.temperature, config.min_ess_fraction)


def log_weights(log_prob: torch.Tensor, allowed: torch.Tensor, config: ExplorerConfig,
                beta: torch.Tensor | None = None) -> torch.Tensor:
    """(n,) unnormalised log resampling weights: -beta * log_prob (beta from ``weight_exponent`` unless
    given), bounded if asked, -inf where not allowed."""
    if beta is None:
        beta = weight_exponent(log_prob, allowed, config)
    logw = torch.where(allowed, -beta * log_prob, torch.full_like(log_prob, -math.inf))
    if config.max_log_weight_ratio is not None:
        finite = torch.where(allowed, logw, torch.full_like(logw, math.nan))
        median = torch.nanmedian(finite)
        logw = torch.minimum(logw, median + config.max_log_weight_ratio)
    return logw


class WeightSummary(NamedTuple):
    """The numbers one step reads back to the host, in the order they are packed on the device."""

    mean_log_prob: float
    ess: float
    max_weight: float
    invalid: float
    rejected: float
    allowed: float
    exponent: float
    log_prob_std: float

    @staticmethod
    def pack(log_prob: torch.Tensor, valid: torch.Tensor, allowed: torch.Tensor, logw: torch.Tensor,
             beta: torch.Tensor) -> torch.Tensor:
        w, vf = torch.softmax(logw, 0), valid.float()
        mean = (log_prob * vf).sum() / vf.sum().clamp(min=1)
        spread = (((log_prob - mean) * vf) ** 2).sum() / vf.sum().clamp(min=1)
        return torch.stack([mean, 1.0 / (w**2).sum(), w.max(), (~valid).sum().float(),
                            (valid & ~allowed).sum().float(), allowed.sum().float(), beta.float(), spread.sqrt()])
