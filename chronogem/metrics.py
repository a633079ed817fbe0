"""Metrics of state sets: the entropy upper bound of the paper (a density model's held-out cross-entropy)
and occupancy of a grid over the root's ground position (the maze, the bodies' sky view) or of bins
along x (the planar bodies)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from chronogem import density, validate


def grid_counts(xy: np.ndarray, extent: tuple[float, float, float, float], cell: float) -> np.ndarray:
    """(nx, ny) counts of points (n, 2) on a grid of ``cell``-sized squares over (x0, x1, y0, y1)."""
    x0, x1, y0, y1 = extent
    nx, ny = int(round((x1 - x0) / cell)), int(round((y1 - y0) / cell))
    h, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[nx, ny], range=[[x0, x1], [y0, y1]])
    return h


def free_space_coverage(xy: np.ndarray, free: np.ndarray, extent: tuple[float, float, float, float],
                        cell: float) -> dict[str, float]:
    """How a point set (n, 2) covers the free cells of a grid (``free``: (nx, ny) bool, same grid):
    the fraction of free cells holding at least one point, and KL(empirical || uniform over free cells)
    in nats (0 for a perfectly even spread; log(#free) when everything sits in one cell)."""
    counts = grid_counts(xy, extent, cell)
    if counts.shape != free.shape:
        raise ValueError(f"grid {counts.shape} does not match the free-cell mask {free.shape}")
    on_free = counts[free]
    total = on_free.sum()
    if total == 0:
        return {"visited_fraction": 0.0, "kl_to_uniform": float("inf")}
    p = on_free / total
    nz = p > 0
    kl = float(np.sum(p[nz] * np.log(p[nz] * free.sum())))
    return {"visited_fraction": float(np.mean(on_free > 0)), "kl_to_uniform": kl}


# -- the entropy upper bound ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EntropyConfig:
    """How ``entropy_upper_bound`` fits its density model. Every method is scored with the same config, so
    the bound compares data sets, not model sizes. The default runs in tens of seconds on a 2-core CPU for
    ~10^4 states of up to 40 coordinates."""

    density: str = "nsf"
    """Density model name (chronogem.density.NAMES)."""

    hparams: tuple[tuple[str, object], ...] = (("hidden_features", 64), ("num_layers", 4), ("backend", "zuko"))
    """Hyperparameters of the density model, as (name, value) pairs checked against its config (lr and
    batch_size are this config's own fields). zuko's NSF because on a 2-core CPU an
    epoch costs 2.3x less CPU time than nflows' NSF of the same width (39 coordinates, batch 512), and for
    less time it scores as well: on 10^4 curved, clustered synthetic states of 39 coordinates, zuko at 40
    epochs and lr 1e-2 reached 14.24 nats in 20 s, nflows at 20 epochs and lr 3e-3 14.43 in 35 s, a Gaussian
    22.3 (one run each, on 2 shared cores). It also compiles on a GPU, where nflows' splines do not."""

    epochs: int = 40
    """Passes over the train part (>= 1)."""

    batch_size: int = 512
    """Minibatch size of the fit (>= 1)."""

    lr: float = 1e-2
    """Adam learning rate (> 0; 1e-2 beat 3e-3 at 40 epochs in the measurement above)."""

    train_fraction: float = 0.5
    """Share of the states the model is fitted on, in (0, 1); the bound is measured on the rest (held out,
    so that an overfitted model cannot push the estimate below the true entropy)."""

    seed: int = 0
    """Seed of the train/held-out split, the model's initialisation and the minibatch order (>= 0)."""

    drop_constant_axes: bool = True
    """Leave out coordinates that take one value over the whole set (up to 1e-6 of their magnitude), such
    as the planar bodies' y coordinates. Such a coordinate has no density: the model's standardisation
    divides it by ~0 and puts an arbitrarily tall spike there, which adds the same arbitrary constant to
    every method's bound (hopper's 4 of 12 constant coordinates took its bounds to about -52 nats) and
    makes exp(entropy) weights such as EWGA's meaningless. The bound is then over the varying coordinates
    (``dims`` in the result)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "epochs", "batch_size")
        validate.integer_at_least(self, 0, "seed")
        validate.positive(self, "lr")
        validate.in_interval(self, "train_fraction", 0.0, 1.0, closed_low=False, closed_high=False)
        validate.boolean(self, "drop_constant_axes")
        density.check_fields(self, "density", "hparams", lr=self.lr, batch_size=self.batch_size)


def constant_axes(x: torch.Tensor, rel_tol: float = 1e-6) -> torch.Tensor:
    """(d,) bool: the columns of ``x`` (n, d) whose range is within ``rel_tol`` of their magnitude (at
    least 1)."""
    span = x.max(0).values - x.min(0).values
    return span <= rel_tol * x.abs().max(0).values.clamp(min=1.0)


def entropy_upper_bound(states: Any, config: EntropyConfig = EntropyConfig(),
                        device: str | torch.device | None = None) -> dict[str, float]:
    """The paper's entropy estimate of a state set ``states`` (n, d) (a torch tensor or anything numpy
    reads; used in float32): fit a density model q on a random ``train_fraction`` of the states and return
    the cross-entropy -mean log q on the held-out rest, in nats.
    Since CE(p, q) = H(p) + KL(p || q) >= H(p), this is an upper bound of the entropy of the distribution p
    the states were drawn from, up to the sampling noise reported as ``standard_error`` (the standard error
    of the held-out mean).

    Returns ``cross_entropy``, ``standard_error``, ``train_cross_entropy`` (the same on the train part: far
    below ``cross_entropy`` means overfitting), ``num_train``, ``num_held_out``, ``dims`` (coordinates
    modelled) and ``constant_axes`` (the indices left out, see ``EntropyConfig.drop_constant_axes``).
    ``device`` defaults to the states' own. Torch's global random state is left untouched."""
    x = torch.as_tensor(states)
    if x.ndim != 2 or x.shape[1] < 1:
        raise ValueError(f"states must be (n, d) with d >= 1, got shape {tuple(x.shape)}")
    n = x.shape[0]
    num_train = int(round(config.train_fraction * n))
    if min(num_train, n - num_train) < 2:
        raise ValueError(f"{n} states are too few: both the train and the held-out part need at least 2 "
                         f"(train_fraction {config.train_fraction} gives {num_train} and {n - num_train})")
    x = x.to(torch.float32)
    if not torch.isfinite(x).all():
        raise ValueError(f"states hold NaN or inf ({int((~torch.isfinite(x)).any(1).sum())} of {n} rows)")
    dropped: list[int] = []
    if config.drop_constant_axes:
        constant = constant_axes(x)
        if constant.all():
            raise ValueError(f"every one of the {x.shape[1]} coordinates is constant over the {n} states: "
                             "a single point has no finite entropy to bound")
        dropped = torch.nonzero(constant).flatten().tolist()
        x = x[:, ~constant]
    device = torch.device(device) if device is not None else x.device
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(config.seed))
    x = x.to(device)
    train, held_out = x[perm[:num_train].to(device)], x[perm[num_train:].to(device)]
    # A forked generator: the metric is reproducible from its seed without reseeding the caller's torch.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = density.make(config.density, x.shape[1], **dict(config.hparams), lr=config.lr,
                             batch_size=config.batch_size).to(device)
    density.fit(model, train, epochs=config.epochs, batch_size=config.batch_size, lr=config.lr,
                generator=torch.Generator(device=device).manual_seed(config.seed))
    nll = -density.log_prob_batched(model, held_out)  # (n_held_out,)
    if not torch.isfinite(nll).all():
        raise RuntimeError(f"{config.density}: the fitted model gives non-finite log-densities on held-out "
                           "states (the fit diverged; lower lr?)")
    return {
        "cross_entropy": float(nll.mean()),
        "standard_error": float(nll.std() / math.sqrt(nll.shape[0])),
        "train_cross_entropy": float(-density.log_prob_batched(model, train).mean()),
        "num_train": num_train,
        "num_held_out": n - num_train,
        "dims": int(x.shape[1]),
        "constant_axes": dropped,
    }


# -- occupancy of grids -----------------------------------------------------------------------------------
def _occupancy(counts: np.ndarray) -> dict[str, float]:
    """Occupancy statistics of a histogram ``counts`` (any shape); see ``coverage``."""
    total = counts.sum()
    occupied = int(np.count_nonzero(counts))
    if total == 0:
        entropy = kl = math.nan
    else:
        p = counts[counts > 0] / total
        entropy = float(-np.sum(p * np.log(p)))
        # Clamped: rounding can leave -1e-16 for a perfectly even spread.
        kl = max(0.0, math.log(occupied) - entropy)
    return {"occupied": occupied, "num_cells": int(counts.size), "occupied_fraction": occupied / counts.size,
            "entropy": entropy, "kl_to_uniform_occupied": kl}


def _check_points(a: np.ndarray, what: str) -> None:
    if not np.isfinite(a).all():
        raise ValueError(f"{what} hold NaN or inf")


def coverage(xy: Any, extent: tuple[float, float, float, float], cell: float) -> dict[str, float]:
    """How points ``xy`` (n, 2) (the root's ground position) spread over a grid of ``cell``-sized squares
    covering extent = (x_min, x_max, y_min, y_max), which must be a whole number of cells on each side.

    - ``occupied``: cells holding at least one point; ``num_cells``: cells in the grid;
      ``occupied_fraction``: their ratio;
    - ``entropy``: H of the empirical distribution over cells, in nats;
    - ``kl_to_uniform_occupied``: KL(empirical || uniform over the occupied cells) = log(occupied) - entropy,
      in nats: 0 when every occupied cell holds as many points, larger the more uneven the spread. It says
      nothing of how many cells are reached (one point in one cell gives 0): read it with ``occupied``.
    - ``num_inside`` / ``num_outside``: points inside the extent / outside it. Points outside are left out
      of every statistic above (cells are half-open [a, b), the last one also holding its upper edge, as in
      numpy.histogram2d). With no point inside, ``entropy`` and ``kl_to_uniform_occupied`` are NaN.

    Non-finite points are an error."""
    xy = np.asarray(xy, np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must be (n, 2), got shape {xy.shape}")
    _check_points(xy, "xy")
    x0, x1, y0, y1 = (float(v) for v in extent)
    if cell <= 0 or x1 <= x0 or y1 <= y0:
        raise ValueError(f"need cell > 0 and a non-empty extent, got cell {cell}, extent {extent}")
    for lo, hi in ((x0, x1), (y0, y1)):
        cells = (hi - lo) / cell
        if abs(cells - round(cells)) > 1e-6 * max(1.0, cells):
            raise ValueError(f"extent side [{lo}, {hi}] is not a whole number of cells of {cell}")
    counts = grid_counts(xy, (x0, x1, y0, y1), cell)  # (nx, ny)
    inside = int(counts.sum())
    return {**_occupancy(counts), "num_inside": inside, "num_outside": xy.shape[0] - inside}


def x_histogram(x: Any, bins: int, range: tuple[float, float]) -> dict[str, Any]:  # noqa: A002 (numpy's name)
    """The 1-D counterpart of ``coverage`` for the planar bodies (hopper, walker2d, halfcheetah move
    along x only): root x positions ``x`` (n,) counted in ``bins`` equal bins over ``range`` = (lo, hi).
    Returns ``counts`` (bins,), ``edges`` (bins + 1,) and the statistics of ``coverage`` over bins
    (``occupied``, ``num_cells``, ``occupied_fraction``, ``entropy``, ``kl_to_uniform_occupied``,
    ``num_inside``, ``num_outside``), points outside ``range`` left out in the same way."""
    x = np.asarray(x, np.float64)
    if x.ndim != 1:
        raise ValueError(f"x must be (n,), got shape {x.shape}")
    _check_points(x, "x")
    lo, hi = (float(v) for v in range)
    if bins < 1 or hi <= lo:
        raise ValueError(f"need bins >= 1 and lo < hi, got bins {bins}, range {range}")
    counts, edges = np.histogram(x, bins=bins, range=(lo, hi))
    inside = int(counts.sum())
    return {"counts": counts, "edges": edges, **_occupancy(counts), "num_inside": inside,
            "num_outside": x.shape[0] - inside}
