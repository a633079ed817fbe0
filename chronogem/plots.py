"""Pictures of state sets: the maze's log-frequency heatmap with its walls, the bodies' sky view."""

from __future__ import annotations

import os

import numpy as np


def save_png(fig, path: str) -> None:
    """Save a matplotlib figure as PNG atomically (temporary file, then rename)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def log_frequency(xy: np.ndarray, extent: tuple[float, float, float, float], cell: float) -> np.ndarray:
    """(nx, ny) log10 of visit counts of points (n, 2) on a grid of ``cell``-sized squares over
    extent = (x_min, x_max, y_min, y_max); NaN where empty."""
    x0, x1, y0, y1 = extent
    nx, ny = max(1, int(np.ceil((x1 - x0) / cell))), max(1, int(np.ceil((y1 - y0) / cell)))
    h, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[nx, ny], range=[[x0, x0 + nx * cell], [y0, y0 + ny * cell]])
    with np.errstate(divide="ignore"):
        return np.where(h > 0, np.log10(np.maximum(h, 1)), np.nan)


def maze_heatmap(path: str, xy: np.ndarray, walls: np.ndarray, title: str, cell: float = 2.0) -> None:
    """Log-frequency heatmap of maze points (n, 2) with the walls (rectangles x0, y0, x1, y1) drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    img = log_frequency(xy, (-100, 100, -100, 100), cell)
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    im = ax.imshow(img.T, origin="lower", extent=(-100, 100, -100, 100), cmap="viridis")
    for x0, y0, x1, y1 in walls:
        x0, y0, x1, y1 = (max(-100, x0), max(-100, y0), min(100, x1), min(100, y1))
        if x1 > x0 and y1 > y0:
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.25"))
    ax.set_xlim(-100, 100)
    ax.set_ylim(-100, 100)
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="log10 count per cell")
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def sky_view(path: str, xy: np.ndarray, title: str, cells: int = 64) -> None:
    """Log-frequency heatmap of root ground positions (n, 2), from above, on a square grid around them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    span = float(np.max(np.abs(xy))) if xy.size else 1.0
    span = max(span, 1e-3) * 1.05
    img = log_frequency(xy, (-span, span, -span, span), 2 * span / cells)
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    im = ax.imshow(img.T, origin="lower", extent=(-span, span, -span, span), cmap="magma")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label="log10 count per cell")
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
