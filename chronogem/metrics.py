"""Coverage metrics of state sets."""

from __future__ import annotations

import numpy as np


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
