"""Importance resampling in log space, on the device: the effective sample size of a set of weights, the
adaptive-tempering exponent that keeps it above a floor, and the draws themselves (multinomial or
systematic). No host synchronisation."""

from __future__ import annotations

import torch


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
