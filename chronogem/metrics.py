"""Metrics of state sets: the entropy upper bound of the paper (a density model's held-out cross-entropy),
a model-free k-nearest-neighbour entropy estimate beside it, a check that a set is not lying on a
lower-dimensional manifold (where differential entropy is minus infinity and both estimates only measure
how thin the set is), and occupancy of a grid over the root's ground position (the maze, the bodies' sky
view) or of bins along x (the planar bodies)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from chronogem import density, validate
from chronogem.dataset import distinct_rows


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


# -- checked states, without their copies ------------------------------------------------------------------
def _checked_states(states: Any) -> torch.Tensor:
    """``states`` (n, d) as a float32 tensor on its own device; a wrong shape or a non-finite value is an
    error."""
    x = torch.as_tensor(states)
    if x.ndim != 2 or x.shape[1] < 1:
        raise ValueError(f"states must be (n, d) with d >= 1, got shape {tuple(x.shape)}")
    x = x.to(torch.float32)
    if not torch.isfinite(x).all():
        raise ValueError(f"states hold NaN or inf ({int((~torch.isfinite(x)).any(1).sum())} of {x.shape[0]} rows)")
    return x


def _distinct_varying(x: torch.Tensor, drop_constant: bool) -> tuple[torch.Tensor, list[int]]:
    """``x`` (n, d) without its copies (``distinct_rows``) and, if ``drop_constant``, without the columns
    that are constant over it (``constant_axes``); returns (m, d') and the dropped column indices."""
    x = x[distinct_rows(x)]
    if not drop_constant:
        return x, []
    constant = constant_axes(x)
    if constant.all():
        raise ValueError(f"every one of the {x.shape[1]} coordinates is constant over the {x.shape[0]} distinct "
                         "states: a single point has no finite entropy to bound")
    return x[:, ~constant], torch.nonzero(constant).flatten().tolist()


def constant_axes(x: torch.Tensor, rel_tol: float = 1e-6) -> torch.Tensor:
    """(d,) bool: the columns of ``x`` (n, d) whose range is within ``rel_tol`` of their magnitude (at
    least 1)."""
    span = x.max(0).values - x.min(0).values
    return span <= rel_tol * x.abs().max(0).values.clamp(min=1.0)


def _standardized(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(z, log_scale): ``x`` (n, d) centred and divided by each column's standard deviation, in float64,
    and the sum of the log deviations (the entropy of x is that of z plus it). Nearest neighbours are then
    taken in a metric where no coordinate dominates by its units."""
    x = x.to(torch.float64)
    std = x.std(0).clamp(min=torch.finfo(torch.float64).tiny)
    return (x - x.mean(0)) / std, torch.log(std).sum()


# -- nearest neighbours ---------------------------------------------------------------------------------
# Elements of one chunk of the pairwise squared-distance matrix (float64: 128 MiB), which bounds memory
# for any number of states; a chunk is one matrix product, so a GPU runs it at full speed.
_DISTANCE_CHUNK_ELEMENTS = 2**24


def nearest_neighbours(points: torch.Tensor, queries: torch.Tensor, k: int,
                       chunk_size: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` nearest other points of ``points[queries]`` among ``points`` (n, d) (distinct rows;
    ``queries`` (q,) indices): Euclidean distances (q, k), increasing, and indices (q, k). Candidates come
    from ||a||^2 + ||b||^2 - 2 a.b in chunks of ``chunk_size`` queries (default: ``_DISTANCE_CHUNK_ELEMENTS``
    distances a chunk); the distances returned are recomputed from the differences, so they keep full
    precision for neighbours far closer than the points' norms. Computed in ``points``' dtype (use
    float64) on its device."""
    n = points.shape[0]
    if not 1 <= k < n:
        raise ValueError(f"need 1 <= k < number of points, got k = {k} with {n} points")
    chunk = chunk_size or max(1, _DISTANCE_CHUNK_ELEMENTS // n)
    sq_norm = points.square().sum(1)  # (n,)
    dists, indices = [], []
    for start in range(0, queries.shape[0], chunk):
        q = queries[start : start + chunk]  # (c,)
        a = points[q]  # (c, d)
        d2 = sq_norm[q][:, None] + sq_norm[None] - 2.0 * a @ points.T  # (c, n)
        d2 = d2.scatter(1, q[:, None], math.inf)  # a point is not its own neighbour
        idx = torch.topk(d2, k, dim=1, largest=False).indices  # (c, k)
        exact = (points[idx] - a[:, None, :]).norm(dim=-1)  # (c, k)
        exact, order = torch.sort(exact, dim=1)
        dists.append(exact)
        indices.append(torch.gather(idx, 1, order))
    return torch.cat(dists), torch.cat(indices)


def log_unit_ball_volume(d: int) -> float:
    """log of the volume of the Euclidean unit ball in ``d`` dimensions, pi^(d/2) / Gamma(d/2 + 1)."""
    return 0.5 * d * math.log(math.pi) - math.lgamma(0.5 * d + 1.0)


# -- the k-nearest-neighbour entropy estimate -----------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class KNNEntropy:
    """What ``knn_entropy`` returns."""

    entropy: float
    """The Kozachenko-Leonenko estimate of the differential entropy, in nats."""

    k: int
    """The neighbour whose distance enters the estimate."""

    num_states: int
    """Rows given."""

    num_distinct: int
    """Rows left without exact copies: the points the estimate is over."""

    dims: int
    """Coordinates the estimate is over (the given ones less ``constant_axes``)."""

    constant_axes: tuple[int, ...]
    """Indices of the coordinates left out for being constant over the distinct rows."""


def kozachenko_leonenko(log_radius: torch.Tensor, k: int, d: int) -> float:
    """The estimate psi(n) - psi(k) + log V_d + d * mean(log r_k) from the log distances ``log_radius``
    (n,) of n points to their k-th nearest neighbour in d dimensions, in nats."""
    n = log_radius.shape[0]
    digamma = torch.special.digamma(torch.tensor([float(n), float(k)], dtype=torch.float64))
    return float(digamma[0] - digamma[1]) + log_unit_ball_volume(d) + d * float(log_radius.to(torch.float64).mean())


def knn_entropy(states: Any, k: int = 3, *, drop_constant_axes: bool = True,
                device: str | torch.device | None = None, chunk_size: int | None = None) -> KNNEntropy:
    """Model-free estimate of the differential entropy of the distribution the states ``states`` (n, d)
    (a torch tensor or anything numpy reads; used in float32) were drawn from: the Kozachenko-Leonenko
    k-nearest-neighbour estimator H = psi(n) - psi(k) + log V_d + d * mean_i log r_i, r_i the distance from
    point i to its k-th nearest other point and V_d the volume of the unit ball (consistent for any k;
    small k has less bias, larger k less variance). Exact copies of a row are removed first (see
    ``distinct_rows``: a copy gives r = 0), so n counts distinct rows; so are constant coordinates, as in
    ``EntropyConfig.drop_constant_axes``. Neighbours are found on the standardised coordinates (each
    column centred and scaled to unit deviation; the log-deviations are added back, so the estimate is of
    the raw coordinates) in float64, by ``nearest_neighbours`` in chunks on ``device`` (default: the
    states' own), so a GPU takes 10^5 states of tens of coordinates in seconds.

    The estimate is meaningless when the states lie on a lower-dimensional manifold (its value then falls
    without bound as n grows): check with ``local_dimension``."""
    x = _checked_states(states)
    num_states = x.shape[0]
    x, dropped = _distinct_varying(x.to(torch.device(device) if device is not None else x.device), drop_constant_axes)
    if x.shape[0] <= k:
        raise ValueError(f"{x.shape[0]} distinct states are too few for the k = {k} nearest-neighbour estimate "
                         "(need more than k)")
    z, log_scale = _standardized(x)
    r, _ = nearest_neighbours(z, torch.arange(z.shape[0], device=z.device), k, chunk_size)
    entropy = kozachenko_leonenko(torch.log(r[:, -1]), k, z.shape[1]) + float(log_scale)
    return KNNEntropy(entropy=entropy, k=k, num_states=num_states, num_distinct=int(z.shape[0]),
                      dims=int(z.shape[1]), constant_axes=tuple(dropped))


# -- is the set full-dimensional? -----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LocalDimension:
    """What ``local_dimension`` returns."""

    median: int
    """Median over the sampled neighbourhoods of their number of non-flat principal directions."""

    full_fraction: float
    """Share of the sampled neighbourhoods with as many non-flat directions as coordinates."""

    neighbours: int
    """Points in each neighbourhood (the centre's nearest others)."""

    dims: int
    """Coordinates of the set."""


def local_dimension(x: torch.Tensor, flat_ratio: float = 1e-3, num_points: int = 512, seed: int = 0,
                    neighbours: int | None = None) -> LocalDimension:
    """Local-PCA dimension of a set of distinct states ``x`` (n, d): around ``num_points`` random centres,
    the centre and its ``neighbours`` nearest others (default max(10, 3 d), at most n - 1) on the
    standardised coordinates; a principal direction of that neighbourhood is flat when its variance is
    below ``flat_ratio`` times the largest.

    A set drawn from a density on d coordinates has no flat direction: in a neighbourhood of 3d points the
    smallest to largest variance ratio is typically 0.05-0.3 (sampling noise; measured on 6-D uniform and
    Gaussian samples in tests/test_metrics.py). A set on a smooth manifold of dimension m < d (the bodies'
    body positions, functions of fewer joint coordinates; a curve) has d - m directions whose ratio shrinks
    with the neighbourhood's size (squared curvature times squared radius, exactly 0 for linearly dependent
    coordinates), well below 1e-3 for a few thousand points on the curves of the tests. The centres are
    drawn with ``seed``; the caller's torch random state is untouched."""
    n, d = x.shape
    k = min(neighbours or max(10, 3 * d), n - 1)
    if k < 1:
        raise ValueError(f"local_dimension needs at least 2 distinct states, got {n}")
    z, _ = _standardized(x)
    generator = torch.Generator().manual_seed(seed)
    centres = torch.randperm(n, generator=generator)[: min(num_points, n)].to(z.device)
    _, idx = nearest_neighbours(z, centres, k)
    hood = torch.cat([z[centres][:, None, :], z[idx]], 1)  # (c, k + 1, d)
    hood = hood - hood.mean(1, keepdim=True)
    variances = torch.linalg.eigvalsh(hood.transpose(1, 2) @ hood / k)  # (c, d), increasing
    rank = (variances >= flat_ratio * variances[:, -1:]).sum(1)  # (c,)
    return LocalDimension(median=int(rank.median()), full_fraction=float((rank == d).float().mean()),
                          neighbours=k, dims=d)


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
    batch_size are this config's own fields). zuko's NSF: on a CPU it fits faster than nflows' NSF of the
    same width and bounds as tightly (docs/density.md)."""

    epochs: int = 40
    """Passes over the train part (>= 1)."""

    batch_size: int = 512
    """Minibatch size of the fit (>= 1)."""

    lr: float = 1e-2
    """Adam learning rate (> 0; 1e-2 beat 3e-3 at 40 epochs in the measurement above)."""

    train_fraction: float = 0.5
    """Share of the distinct states the model is fitted on, in (0, 1); the bound is measured on the rest
    (held out, so that an overfitted model cannot push the estimate below the true entropy). Exact copies of
    a state are removed before the split (``distinct_rows``), so no held-out state has a copy in the train
    part."""

    seed: int = 0
    """Seed of the train/held-out split, the model's initialisation and the minibatch order (>= 0)."""

    drop_constant_axes: bool = True
    """Leave out coordinates that take one value over the whole set (up to 1e-6 of their magnitude), such
    as the planar bodies' y coordinates. Such a coordinate has no density: the model's standardisation
    divides it by ~0 and puts an arbitrarily tall spike there, which adds the same arbitrary constant to
    every method's bound (hopper's 4 of 12 constant coordinates took its bounds to about -52 nats) and
    makes exp(entropy) weights such as EWGA's meaningless. The bound is then over the varying coordinates
    (``dims`` in the result)."""

    flat_ratio: float = 1e-3
    """Threshold of the degeneracy check (``local_dimension``): a principal direction of a k-nearest-
    neighbour neighbourhood whose variance is below this fraction of the neighbourhood's largest is flat,
    and the set is flagged ``degenerate`` when the median neighbourhood has a flat direction. A set on a
    lower-dimensional manifold (a curve in 3-D; the bodies' body positions, functions of fewer joint
    coordinates) has no differential entropy (it is minus infinity): its bound only says how sharply the
    model fits a thin set, and falls as the set grows. Full-dimensional samples give ratios of 0.05-0.3."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "epochs", "batch_size")
        validate.integer_at_least(self, 0, "seed")
        validate.positive(self, "lr")
        validate.in_interval(self, "train_fraction", 0.0, 1.0, closed_low=False, closed_high=False)
        validate.boolean(self, "drop_constant_axes")
        validate.positive(self, "flat_ratio")
        density.check_fields(self, "density", "hparams", lr=self.lr, batch_size=self.batch_size)



def split_distinct(x: torch.Tensor, train_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The train and held-out rows of ``x`` (n, d), distinct rows (``distinct_rows``), split at random
    (``seed``) in the ratio ``train_fraction``: (round(train_fraction * n), d) and the rest."""
    n = x.shape[0]
    num_train = int(round(train_fraction * n))
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).to(x.device)
    return x[perm[:num_train]], x[perm[num_train:]]


def entropy_upper_bound(states: Any, config: EntropyConfig = EntropyConfig(),
                        device: str | torch.device | None = None) -> dict[str, Any]:
    """The paper's entropy estimate of a state set ``states`` (n, d) (a torch tensor or anything numpy
    reads; used in float32): remove exact copies of a state (``distinct_rows``), fit a density model q on a
    random ``train_fraction`` of the distinct states and return the cross-entropy -mean log q on the
    held-out rest, in nats.
    Since CE(p, q) = H(p) + KL(p || q) >= H(p), this is an upper bound of the entropy of the distribution p
    the states were drawn from, up to the sampling noise reported as ``standard_error`` (the standard error
    of the held-out mean). When p has no density on the coordinates given (the set lies on a manifold of
    lower dimension), H(p) is minus infinity and the bound is not a measure of spread: ``degenerate`` says
    so (``EntropyConfig.flat_ratio``).

    Returns ``cross_entropy``, ``standard_error``, ``train_cross_entropy`` (the same on the train part: far
    below ``cross_entropy`` means overfitting), ``num_states`` (rows given), ``num_distinct`` (rows without
    copies), ``num_train``, ``num_held_out`` (their split), ``dims`` (coordinates modelled),
    ``constant_axes`` (the indices left out, see ``EntropyConfig.drop_constant_axes``), ``local_dims`` (the
    median local-PCA dimension, ``local_dimension``) and ``degenerate`` (local_dims < dims).
    ``device`` defaults to the states' own. Torch's global random state is left untouched."""

    x = _checked_states(states)
    if not 0.0 < config.train_fraction < 1.0:
        raise ValueError(f"train_fraction must be in (0, 1), got {config.train_fraction}")
    num_states = x.shape[0]
    x, dropped = _distinct_varying(x, config.drop_constant_axes)
    n = x.shape[0]
    num_train = int(round(config.train_fraction * n))
    if min(num_train, n - num_train) < 2:
        raise ValueError(f"{n} distinct states are too few: both the train and the held-out part need at least "
                         f"2 (train_fraction {config.train_fraction} gives {num_train} and {n - num_train})")
    device = torch.device(device) if device is not None else x.device
    x = x.to(device)
    local = local_dimension(x, config.flat_ratio, seed=config.seed)
    train, held_out = split_distinct(x, config.train_fraction, config.seed)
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
        "num_states": num_states,
        "num_distinct": n,
        "num_train": num_train,
        "num_held_out": n - num_train,
        "dims": int(x.shape[1]),
        "constant_axes": dropped,
        "local_dims": local.median,
        "degenerate": local.median < x.shape[1],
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
