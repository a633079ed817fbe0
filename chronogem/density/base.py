"""The shared base of every density model: standardisation, log_prob/sample, one fit routine, save/load.

A model sees standardised inputs ``z = (x - loc) / scale``; ``loc`` and ``scale`` are buffers (saved with
the model) taken from the data the model is fitted on. ``log_prob`` adds the Jacobian of that affine map, so
it is a density over the raw inputs. ChronoGEM's population spreads step after step (the maze: from a point
to the whole maze), so ``fit`` refreshes the statistics by default at every call; the networks then adapt
over the same epoch, warm-started from the previous step.

Inputs are 2-D floating-point torch tensors of the model's width on the model's device; anything else
(a numpy array, integers, a wrong width) is refused by name. ``log_prob`` checks only what needs no host
synchronisation (it runs inside CUDA graphs and compiled code); ``fit`` also checks that the rows it
fits on are finite.

``log_prob`` is finite for every finite input, however far: beyond ``MAX_STANDARDIZED`` standard deviations
from the data the model sees the point clamped to that distance and the density falls off exponentially
(a Laplace tail, one nat per standard deviation per coordinate), and a log-density below
``LOG_PROB_FLOOR`` is reported as the floor, so float32 overflow inside a model can give neither -inf nor
NaN.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from typing import Any, Callable, Iterator

import torch
from torch import nn

Reduce = Callable[[torch.Tensor], torch.Tensor]  # a sum over processes (chronogem.distributed.Dist.sum)

# The smallest scale used for standardisation, relative to the largest coordinate scale: a coordinate
# that never moves (hopper's y) must not blow up to infinity when divided by its zero spread.
_MIN_RELATIVE_SCALE = 1e-3
_MIN_ABSOLUTE_SCALE = 1e-6

# Standardised coordinates beyond this are clamped before the model sees them (the Laplace tail above takes
# over). Rows a model was fitted on never reach it: a standardised sample of n rows stays within sqrt(n)
# (724 at ChronoGEM's 2^19 candidates). Every model's _log_prob is finite on [-1e4, 1e4]^d in float32
# (tests/test_density.py, at 1e20 every model but the Gaussian and the mixture gave -inf or NaN unclamped).
MAX_STANDARDIZED = 1e4
# Log-densities below this are reported as it: far below anything a point within MAX_STANDARDIZED of the
# data gets (about -0.5 d 1e8 for a Gaussian), and far enough above float32's range that sums over many
# points stay finite.
LOG_PROB_FLOOR = -1e20


class DensityModel(nn.Module):
    """Base class. Subclasses implement ``_log_prob(z)`` (and ``_sample(n)``) on standardised inputs."""

    name: str = ""
    config: Any

    def __init__(self, dim: int, config: Any):
        super().__init__()
        if dim < 1:
            raise ValueError(f"{self.name}: dim must be >= 1, got {dim}")
        self.dim = dim
        self.config = config
        self.register_buffer("loc", torch.zeros(dim))
        self.register_buffer("scale", torch.ones(dim))

    # -- standardisation ----------------------------------------------------------------------------
    @torch.no_grad()
    def set_standardization(self, data: torch.Tensor, mask: torch.Tensor | None = None,
                            reduce: Reduce | None = None) -> None:
        """Take ``loc``/``scale`` from ``data`` (n, dim), or from its rows where ``mask`` (n,) is true:
        per-coordinate mean and standard deviation, the deviation floored so constant coordinates stay
        finite. No host synchronisation. ``reduce`` (a sum over processes, chronogem.distributed) makes
        the statistics those of every process's rows together: two passes (masked sums and count, then
        centred squares), so the variance is as accurate as on one process."""
        data = self._check(data).to(self.loc.dtype)
        w = torch.ones(data.shape[0], device=data.device, dtype=data.dtype) if mask is None else mask.to(data.dtype)
        data = torch.where(w[:, None] > 0, data, torch.zeros_like(data))  # masked rows may hold NaN
        if reduce is None:
            count = w.sum().clamp(min=1.0)
            loc = (w[:, None] * data).sum(0) / count
            var = (w[:, None] * (data - loc) ** 2).sum(0) / (count - 1.0).clamp(min=1.0)
        else:
            sums = reduce(torch.cat([(w[:, None] * data).sum(0), w.sum()[None]]))  # one collective: (dim + 1,)
            count = sums[-1].clamp(min=1.0)
            loc = sums[:-1] / count
            var = reduce((w[:, None] * (data - loc) ** 2).sum(0)) / (count - 1.0).clamp(min=1.0)
        std = torch.where(count > 1, var.sqrt(), torch.ones_like(var))
        floor = torch.clamp(std.max() * _MIN_RELATIVE_SCALE, min=_MIN_ABSOLUTE_SCALE)
        self.loc.copy_(loc)
        self.scale.copy_(torch.maximum(std, floor))

    def standardize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.loc) / self.scale

    # -- the interface --------------------------------------------------------------------------------
    def log_prob(self, x: torch.Tensor, check_finite: bool = True) -> torch.Tensor:
        """(batch,) log-density of the raw inputs x (batch, dim), finite for finite x (see the module
        docstring). A non-finite input is refused by name (one host read of a flag); the hot paths
        (ChronoGEM's scoring, the fits, SMM's reward: compiled or captured code, masked rows that may hold
        anything) pass ``check_finite=False``, and then NaN in a row gives NaN for that row, with no host
        synchronisation."""
        x = self._check(x)
        if x.device != self.loc.device:
            raise ValueError(f"{self.name}: inputs are on {x.device}, the model on {self.loc.device}")
        if check_finite:
            bad = (~torch.isfinite(x).all(-1)).sum()
            if bad.item():
                raise ValueError(f"{self.name}: log_prob got {bad.item()} of {x.shape[0]} input rows with NaN or inf")
        z = self.standardize(x.to(self.loc.dtype))
        inside = z.clamp(-MAX_STANDARDIZED, MAX_STANDARDIZED)
        tail = (z - inside).abs().sum(-1)
        return (self._log_prob(inside) - torch.log(self.scale).sum() - tail).clamp(min=LOG_PROB_FLOOR)

    @torch.no_grad()
    def sample(self, n: int) -> torch.Tensor:
        """(n, dim) samples in raw coordinates."""
        return self._sample(n) * self.scale + self.loc

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    # -- a model's own maximum-likelihood fit ---------------------------------------------------------
    @property
    def fits_exactly(self) -> bool:
        """Whether ``fit`` hands the fit to the model's ``fit_exactly`` (a closed form, EM) instead of
        training it by Adam minibatches; a model with such a solver says so from its config."""
        return False

    def fit_exactly(self, z: torch.Tensor, weights: torch.Tensor, reduce: Reduce | None = None,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """Set the parameters to the maximum-likelihood fit of standardised rows ``z`` (n, dim) weighted
        by ``weights`` (n,) (1 for a row, 0 for a masked one, whose z is 0), over every process's rows
        with ``reduce``; ``generator`` draws whatever the solver draws. Returns the mean negative
        log-likelihood of z at each of the solver's steps, (steps,). Models whose ``fits_exactly`` is true
        implement it."""
        raise NotImplementedError(f"{self.name} has no exact fit")

    def _sample(self, n: int) -> torch.Tensor:
        raise NotImplementedError(f"{self.name} cannot sample")

    def _check(self, x: torch.Tensor, what: str = "inputs") -> torch.Tensor:
        """``x`` if it is a floating-point torch tensor (batch, dim), else a clear error. Types, shapes and
        dtypes only: no host synchronisation."""
        if not isinstance(x, torch.Tensor):
            kind = f"{type(x).__module__}.{type(x).__qualname__}".replace("builtins.", "")
            raise TypeError(f"{self.name}: {what} must be a torch.Tensor of shape (batch, {self.dim}), got a "
                            f"{kind} (convert it with torch.as_tensor)")
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"{self.name}: expected {what} of shape (batch, {self.dim}), got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(f"{self.name}: {what} must be floating point, got dtype {x.dtype}")
        return x

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


# -- training -------------------------------------------------------------------------------------------
@dataclasses.dataclass
class FitResult:
    """What ``fit`` returns: the optimiser (pass it back in to warm-start) and the per-step losses."""

    optimizer: torch.optim.Optimizer | None  # None after an exact fit given none (it has no optimiser state)
    losses: torch.Tensor  # (steps,) mean negative log-likelihood of each minibatch (or solver step), on the model's device


def make_optimizer(model: DensityModel, lr: float | None = None) -> torch.optim.Optimizer:
    """Adam at ``lr`` (default: the model config's ``lr``)."""
    return torch.optim.Adam(model.parameters(), lr=model.config.lr if lr is None else lr)


def fit_step(
    model: DensityModel, optimizer: torch.optim.Optimizer, batch: torch.Tensor, mask: torch.Tensor | None = None,
    reduce: Reduce | None = None,
) -> torch.Tensor:
    """One maximum-likelihood step on ``batch`` (b, dim), counting only rows where ``mask`` (b,) is true
    if given (masked rows may hold anything, NaN included). Returns the minibatch loss, a 0-d tensor (no
    host sync). With ``reduce`` (a sum over processes) the minibatch is every process's ``batch``
    together: the loss is the masked mean over all of them, so each process's gradient is weighted by its
    count of valid rows, and the gradients and the loss are summed in one collective before the step."""
    optimizer.zero_grad(set_to_none=True)
    if reduce is not None:
        return _data_parallel_step(model, optimizer, batch, mask, reduce)
    if mask is None:
        loss = -model.log_prob(batch, check_finite=False).mean()
    else:
        safe = torch.where(mask[:, None], batch, model.loc.expand_as(batch))
        loss = -(model.log_prob(safe, check_finite=False) * mask).sum() / mask.sum().clamp(min=1)
    loss.backward()
    optimizer.step()
    return loss.detach()


def _data_parallel_step(model: DensityModel, optimizer: torch.optim.Optimizer, batch: torch.Tensor,
                        mask: torch.Tensor | None, reduce: Reduce) -> torch.Tensor:
    """fit_step over all processes: backward on the local sum of -log_prob, then one sum of the flattened
    gradients with the local loss sum and count, then division by the global count (so the gradient is
    that of the global masked mean, whatever each process's share of valid rows)."""
    if mask is None:
        mask = torch.ones(batch.shape[0], device=batch.device, dtype=torch.bool)
    safe = torch.where(mask[:, None], batch, model.loc.expand_as(batch))
    loss_sum = -(model.log_prob(safe, check_finite=False) * mask).sum()
    loss_sum.backward()
    # The same graph on every process, so the same parameters have gradients everywhere.
    params = [p for p in model.parameters() if p.grad is not None]
    grads = [p.grad for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads] + [loss_sum.detach()[None], mask.sum().to(loss_sum.dtype)[None]])
    flat = reduce(flat)
    count = flat[-1].clamp(min=1)
    offset = 0
    for p, g in zip(params, grads):
        p.grad = (flat[offset : offset + g.numel()] / count).view_as(p).to(p.dtype)
        offset += g.numel()
    optimizer.step()
    return flat[-2] / count


def num_minibatches(n: int, batch_size: int) -> int:
    """How many minibatches ``minibatches`` gives for ``n`` rows: whole ones only, at least one."""
    return max(1, n // batch_size)


def minibatches(n: int, batch_size: int, device: torch.device, generator: torch.Generator | None) -> Iterator[torch.Tensor]:
    """Index tensors of shuffled minibatches covering ``n`` rows once; the last, shorter one is dropped
    unless it is the only one (so every step has the same shape, which compiled steps need)."""
    perm = torch.randperm(n, device=device, generator=generator)
    steps = num_minibatches(n, batch_size)
    for i in range(steps):
        yield perm[i * batch_size : (i + 1) * batch_size]


def fit(
    model: DensityModel,
    data: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    epochs: int = 1,
    batch_size: int | None = None,
    lr: float | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    standardize: bool = True,
    generator: torch.Generator | None = None,
    step_fn: Any = None,
    reduce: Reduce | None = None,
) -> FitResult:
    """Maximum-likelihood training of ``model`` on ``data`` (n, dim) for ``epochs`` passes.

    ``data`` is a floating-point torch tensor (moved to the model's device). ``mask`` (n,) keeps only some
    rows (ChronoGEM drops diverged states this way; masked rows may hold NaN). The rows fitted on must be
    finite, and on one process a mask must keep at least one (checked with one host synchronisation);
    empty data, ``epochs`` or ``batch_size`` below 1 and ``lr`` <= 0 are errors. ``batch_size`` and
    ``lr`` default to the model config's values. Pass the returned optimiser back in to warm-start
    (ChronoGEM trains one epoch per step, the same model and optimiser throughout). ``standardize``
    refreshes loc/scale from the data first. ``step_fn`` replaces ``fit_step`` (for instance a compiled
    version of it) and must have the same signature. ``reduce`` (a sum over processes,
    chronogem.distributed) trains one model data-parallel on every process's ``data``: global
    standardisation, and (unless ``step_fn`` is given) ``fit_step`` with ``reduce``; every process must
    hold the same number of rows (the same number of steps), and ``batch_size`` is then each process's
    share of the global minibatch.

    A model with a maximum-likelihood solver of its own (``model.fits_exactly``: the Gaussian's closed
    form, the mixture's EM, chosen by their config's ``solver``) is fitted by it after the
    standardisation: ``epochs``, ``batch_size``, ``lr`` and ``step_fn`` are then unused, ``optimizer`` is
    handed back untouched, and the losses are the solver's (one per step, in raw coordinates)."""
    data, mask = _checked_inputs(model, data, mask, epochs, batch_size, lr)
    _check_rows(model, data, mask, alone=reduce is None)
    if standardize:
        model.set_standardization(data, mask, reduce)
    if model.fits_exactly:
        return _fit_exactly(model, data, mask, optimizer, reduce, generator)
    if optimizer is None:
        optimizer = make_optimizer(model, lr)
    elif lr is not None:
        for group in optimizer.param_groups:
            group["lr"] = lr
    batch_size = model.config.batch_size if batch_size is None else batch_size
    step = step_fn or (fit_step if reduce is None else functools.partial(fit_step, reduce=reduce))
    model.train()
    losses = []
    for _ in range(epochs):
        for idx in minibatches(data.shape[0], batch_size, data.device, generator):
            losses.append(step(model, optimizer, data[idx], None if mask is None else mask[idx]))
    model.eval()
    return FitResult(optimizer=optimizer, losses=torch.stack(losses))


def _checked_inputs(model: DensityModel, data: torch.Tensor, mask: torch.Tensor | None, epochs: int,
                    batch_size: int | None, lr: float | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``fit``'s data on the model's device and its mask as booleans, after the checks of their types,
    shapes and of the fit's settings (no host synchronisation)."""
    data = model._check(data, "the data to fit").to(model.loc.device, model.loc.dtype)
    n = data.shape[0]
    if n == 0:
        raise ValueError(f"{model.name}: the data to fit has no rows")
    for name, value in (("epochs", epochs), ("batch_size", batch_size)):
        if value is not None and (not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 1):
            raise ValueError(f"{model.name}: fit's {name} must be an integer >= 1, got {value!r}")
    if lr is not None and not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ValueError(f"{model.name}: fit's lr must be a finite number > 0, got {lr!r}")
    if mask is not None:
        if not isinstance(mask, torch.Tensor) or mask.shape != (n,):
            shape = tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise ValueError(f"{model.name}: the mask must be a torch.Tensor of shape ({n},), one entry per row "
                             f"of the data, got {shape}")
        mask = mask.to(model.loc.device, torch.bool)
    return data, mask


def _fit_exactly(model: DensityModel, data: torch.Tensor, mask: torch.Tensor | None,
                 optimizer: torch.optim.Optimizer | None, reduce: Reduce | None,
                 generator: torch.Generator | None) -> FitResult:
    """``fit`` for a model with its own solver: masked rows weigh 0 (their values, NaN included, are
    replaced by the mean), and the solver's losses get the standardisation's Jacobian."""
    weights = torch.ones(data.shape[0], device=data.device, dtype=data.dtype) if mask is None else mask.to(data.dtype)
    z = torch.where(weights[:, None] > 0, model.standardize(data), torch.zeros_like(data))
    losses = model.fit_exactly(z, weights, reduce, generator) + torch.log(model.scale).sum()
    model.eval()
    return FitResult(optimizer=optimizer, losses=losses)


def _check_rows(model: DensityModel, data: torch.Tensor, mask: torch.Tensor | None, alone: bool) -> None:
    """The rows ``fit`` would fit on (all, or where ``mask`` is true) are finite, and, on one process
    (``alone``), there is at least one. One host synchronisation."""
    bad_rows = ~torch.isfinite(data).all(1)
    if mask is None:
        bad = int(bad_rows.sum())
        if bad:
            raise ValueError(f"{model.name}: the data to fit holds NaN or inf ({bad} of {data.shape[0]} rows)")
        return
    bad, kept = torch.stack([(bad_rows & mask).sum(), mask.sum()]).tolist()
    if alone and kept == 0:
        raise ValueError(f"{model.name}: the mask keeps none of the {data.shape[0]} rows: nothing to fit on")
    if bad:
        raise ValueError(f"{model.name}: {bad} of the {kept} rows the mask keeps hold NaN or inf")


@torch.no_grad()
def log_prob_batched(model: DensityModel, x: torch.Tensor, batch_size: int = 2**16, fn: Any = None) -> torch.Tensor:
    """``model.log_prob`` (or ``fn``, e.g. a compiled version of it) over many points in chunks (bounded
    memory); (n,)."""
    fn = fn or model.log_prob
    x = model._check(x)
    if not isinstance(batch_size, numbers.Integral) or isinstance(batch_size, bool) or batch_size < 1:
        raise ValueError(f"{model.name}: log_prob_batched's batch_size must be an integer >= 1, got {batch_size!r}")
    if x.shape[0] == 0:
        return fn(x)
    return torch.cat([fn(x[i : i + batch_size]) for i in range(0, x.shape[0], batch_size)])


def cross_entropy(model: DensityModel, x: torch.Tensor, batch_size: int = 2**16) -> float:
    """-mean log_prob over ``x`` in nats: an upper bound of the entropy of the distribution x came from."""
    return float(-log_prob_batched(model, x, batch_size).mean())


def gaussian_log_prob(z: torch.Tensor) -> torch.Tensor:
    """Standard normal log-density summed over the last axis."""
    return -0.5 * (z**2).sum(-1) - 0.5 * z.shape[-1] * math.log(2 * math.pi)
