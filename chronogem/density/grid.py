"""A smoothed histogram on a grid: the density of a few coordinates (the maze's two) in closed form.

The fitted rows' weights are binned on a regular grid of ``cells`` cells per coordinate over [-extent,
extent] standard deviations of the rows (the base class's standardisation), the counts are smoothed by a
Gaussian kernel of ``bandwidth`` cells (separably, coordinate after coordinate), mixed with a uniform share
``floor`` over the grid so that no cell has zero density, and normalised to integrate to one over the
grid. ``log_prob`` reads the cell of each point; outside the grid the density falls off by one nat per cell
beyond the edge. The fit is exact (``fits_exactly``: no epochs, no optimiser) and costs one pass over the
rows, so a ChronoGEM step on the maze costs what its simulation costs. The table has cells^dim entries: the
model is for dim <= 3.
"""

from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn.functional as F

from chronogem import validate
from chronogem.density.base import DensityModel, Reduce

MAX_DIM = 3


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """A smoothed histogram over standardised coordinates."""

    cells: int = 128
    """Cells per coordinate (>= 2); the table holds cells^dim log-densities."""

    bandwidth: float = 1.0
    """Standard deviation of the smoothing kernel, in cells (>= 0; 0: the raw histogram)."""

    extent: float = 4.0
    """Half-width of the grid in standard deviations of the fitted rows (> 0): a uniform spread over an
    interval reaches 1.73 of them, so 4 leaves room for outliers and for points a step beyond the rows."""

    floor: float = 1e-3
    """Share of the mass spread uniformly over the grid (in (0, 1)): every cell keeps a finite density."""

    lr: float = 1e-3
    """Unused by the exact fit; kept because every model's config carries ``density.fit``'s defaults."""

    batch_size: int = 128
    """Unused by the exact fit (see ``lr``)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 2, "cells")
        validate.at_least(self, 0.0, "bandwidth")
        validate.positive(self, "extent")
        validate.require(self, "floor", lambda v: 0.0 < v < 1.0, "in (0, 1)")


def _smooth(hist: torch.Tensor, bandwidth: float) -> torch.Tensor:
    """``hist`` (cells,) * dim convolved with a normalised Gaussian of ``bandwidth`` cells along each axis
    (zero padding: mass smoothed past the edge is lost, then restored by the normalisation)."""
    if bandwidth <= 0:
        return hist
    radius = max(1, int(math.ceil(3 * bandwidth)))
    offsets = torch.arange(-radius, radius + 1, dtype=hist.dtype, device=hist.device)
    kernel = torch.exp(-0.5 * (offsets / bandwidth) ** 2)
    kernel = (kernel / kernel.sum())[None, None]
    for axis in range(hist.ndim):
        moved = hist.movedim(axis, -1)
        shape = moved.shape
        flat = F.conv1d(moved.reshape(-1, 1, shape[-1]), kernel, padding=radius)
        hist = flat.reshape(shape).movedim(-1, axis)
    return hist


class Grid(DensityModel):
    """A smoothed histogram (``GridConfig``) over dim <= 3 coordinates, fitted in closed form."""

    name = "grid"

    def __init__(self, dim: int, config: GridConfig = GridConfig()):
        super().__init__(dim, config)
        if dim > MAX_DIM:
            raise ValueError(f"grid: a table of {config.cells}^{dim} cells; the model is for dim <= {MAX_DIM}")
        self.width = 2.0 * config.extent / config.cells  # of a cell, in standard deviations
        # log-density of each cell in standardised coordinates; uniform over the grid before any fit
        self.register_buffer("table", torch.full((config.cells,) * dim, -dim * math.log(2.0 * config.extent)))

    @property
    def fits_exactly(self) -> bool:
        return True

    def _cells(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each row's flat cell index, clamped to the grid, and its distance beyond the grid in cells."""
        n = self.config.cells
        u = (z + self.config.extent) / self.width
        inside = torch.nan_to_num(u, nan=0.0).clamp(0.0, n - 1e-3)  # a NaN row reads cell 0 (its NaN is kept below)
        idx = inside.long()
        flat = torch.zeros(z.shape[0], dtype=torch.long, device=z.device)
        for axis in range(self.dim):
            flat = flat * n + idx[:, axis]
        return flat, (u - inside).abs().sum(-1)

    def _sample(self, n: int) -> torch.Tensor:
        """A cell drawn by its mass, then a uniform point inside it (standardised coordinates)."""
        cells = self.config.cells
        flat = torch.multinomial(self.table.reshape(-1).exp(), n, replacement=True)
        idx = torch.stack([(flat // cells**(self.dim - 1 - a)) % cells for a in range(self.dim)], -1)
        return (idx + torch.rand(n, self.dim, device=idx.device)) * self.width - self.config.extent

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        flat, beyond = self._cells(z)
        return self.table.reshape(-1)[flat] - beyond  # one nat per cell beyond the edge; NaN rows stay NaN

    @torch.no_grad()
    def fit_exactly(self, z: torch.Tensor, weights: torch.Tensor, reduce: Reduce | None = None,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """Bin the weighted rows ``z`` (n, dim) (masked rows weigh 0; rows beyond the grid in its edge
        cells), smooth, floor and normalise. With ``reduce`` the counts are every process's (one sum).
        Returns (1,): the mean negative log-likelihood of the rows under the fit (standardised)."""
        cfg = self.config
        w = weights.to(z.dtype)
        flat, _ = self._cells(z)
        counts = torch.zeros(cfg.cells**self.dim, dtype=torch.float64, device=z.device)
        counts.index_add_(0, flat, w.to(torch.float64))
        if reduce is not None:
            counts = reduce(counts)
        smooth = _smooth(counts.reshape((cfg.cells,) * self.dim), cfg.bandwidth).reshape(-1).clamp(min=0.0)
        p = (1 - cfg.floor) * smooth / smooth.sum().clamp(min=1e-300) + cfg.floor / counts.numel()
        table = torch.log(p) - self.dim * math.log(self.width)
        self.table.copy_(table.reshape(self.table.shape).to(self.table.dtype))
        nll = -(self.table.reshape(-1)[flat] * w).sum() / w.sum().clamp(min=1.0)
        return nll[None]
