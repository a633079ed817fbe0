"""Pictures of state sets: the maze's log-frequency heatmap with its walls, the bodies' sky view, and
the comparisons of methods (entropy boxes, heatmaps side by side on one colour scale, x histograms)."""

from __future__ import annotations

import numpy as np

from chronogem.files import save_png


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
    save_png(path, fig)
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
    save_png(path, fig)
    plt.close(fig)


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display), imported when first drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def entropy_boxplot(path: str, entropies: dict[str, list[float]], title: str) -> None:
    """One box per method of its entropy upper bounds (nats; e.g. one per seed), the values drawn on top
    (with a handful of seeds the box alone hides how few there are)."""
    if not entropies:
        raise ValueError("entropy_boxplot: no methods to draw")
    plt = pyplot()
    names = list(entropies)
    values = [np.asarray(entropies[n], np.float64) for n in names]
    fig, ax = plt.subplots(figsize=(max(3.5, 1.1 * len(names) + 1.5), 4.0))
    ax.boxplot(values, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names)
    for i, v in enumerate(values, start=1):
        # A fixed small jitter so points of equal value stay visible and the picture is reproducible.
        jitter = np.linspace(-0.08, 0.08, len(v)) if len(v) > 1 else np.zeros(1)
        ax.plot(i + jitter, v, "o", ms=4, color="C1", alpha=0.8)
    ax.set_ylabel("entropy upper bound (nats)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


def heatmap_grid(path: str, panels: list[tuple[str, np.ndarray]], extent: tuple[float, float, float, float],
                 cell: float, walls: np.ndarray | None = None) -> None:
    """Side-by-side log-frequency heatmaps of several point sets ``panels`` = [(title, xy (n, 2)), ...] over
    the same grid (extent = (x_min, x_max, y_min, y_max), ``cell``-sized squares) and one colour scale, so
    that panels compare by colour. ``walls`` (rectangles x0, y0, x1, y1), if given, are drawn as in
    ``maze_heatmap``; without them this is the bodies' sky view."""
    if not panels:
        raise ValueError("heatmap_grid: no panels to draw")
    plt = pyplot()
    from matplotlib.patches import Rectangle

    x0, x1, y0, y1 = extent
    images = [log_frequency(np.asarray(xy, np.float64).reshape(-1, 2), extent, cell) for _, xy in panels]
    finite = [img[np.isfinite(img)] for img in images]
    top = max((float(f.max()) for f in finite if f.size), default=1.0)
    vmax = max(top, 1e-6)  # log10 of a count: 0 is one point per cell, the floor of every panel
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels) + 1.0, 3.8), squeeze=False)
    im = None
    for ax, (title, _), img in zip(axes[0], panels, images):
        nx, ny = img.shape
        # log_frequency rounds the grid up to whole cells; draw it over the cells it counted on.
        im = ax.imshow(img.T, origin="lower", extent=(x0, x0 + nx * cell, y0, y0 + ny * cell),
                       cmap="viridis" if walls is not None else "magma", vmin=0.0, vmax=vmax)
        if walls is not None:
            for wx0, wy0, wx1, wy1 in np.asarray(walls).reshape(-1, 4):
                wx0, wy0, wx1, wy1 = max(x0, wx0), max(y0, wy0), min(x1, wx1), min(y1, wy1)
                if wx1 > wx0 and wy1 > wy0:
                    ax.add_patch(Rectangle((wx0, wy0), wx1 - wx0, wy1 - wy0, color="0.25"))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("x")
    axes[0][0].set_ylabel("y")
    fig.colorbar(im, ax=list(axes[0]), label="log10 count per cell", shrink=0.9)
    save_png(path, fig)
    plt.close(fig)


def x_histograms(path: str, xs: dict[str, np.ndarray], bins: int = 60, title: str = "") -> None:
    """Overlaid histograms of root x positions, one per method (the planar bodies move along x only), on
    shared bins spanning every method's points; counts on a log scale so thin tails show."""
    if not xs:
        raise ValueError("x_histograms: no methods to draw")
    plt = pyplot()
    arrays = {k: np.asarray(v, np.float64).ravel() for k, v in xs.items()}
    everything = np.concatenate([a[np.isfinite(a)] for a in arrays.values()])
    lo, hi = (float(everything.min()), float(everything.max())) if everything.size else (0.0, 1.0)
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    edges = np.linspace(lo, hi, bins + 1)
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for name, a in arrays.items():
        ax.hist(a[np.isfinite(a)], bins=edges, histtype="step", lw=1.5, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("root x")
    ax.set_ylabel("count per bin")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


def entropy_panels(path: str, panels: dict[str, dict[str, list[float]]],
                   ylabel: str = "entropy upper bound (nats)") -> None:
    """One panel per env of ``panels`` = {env: {method: [entropy per seed]}}: every seed as a dot and the
    mean as a short thick line (ChronoGEM's in orange), ``ylabel`` naming the estimate. Lines, not bars
    from 0: these entropies are often negative, and each panel's axis spans only its own values so that
    the gaps show."""
    if not panels:
        raise ValueError("entropy_panels: no panels to draw")
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2), squeeze=False)
    for ax, (env, entropies) in zip(axes[0], panels.items()):
        for i, (method, v) in enumerate(entropies.items()):
            ax.hlines(np.mean(v), i - 0.3, i + 0.3, colors="tab:orange" if method == "chronogem" else "tab:gray", lw=4)
            ax.plot([i] * len(v), v, "k.", ms=6)
        ax.set_xticks(range(len(entropies)), list(entropies), rotation=30)
        ax.set_title(env)
        ax.set_ylabel(ylabel)
        lo = min(min(v) for v in entropies.values())
        hi = max(max(v) for v in entropies.values())
        pad = 0.15 * (hi - lo) + 1e-6
        ax.set_ylim(lo - pad, hi + pad)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


def bar_chart(path: str, labels: list[str], values: list[float], ylabel: str, title: str) -> None:
    """One labelled bar per value, the value written above it (benchmark speeds)."""
    if len(labels) != len(values) or not labels:
        raise ValueError(f"bar_chart: {len(labels)} labels for {len(values)} values")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(labels) + 1.5), 4.0))
    bars = ax.bar(range(len(values)), values, color="C0")
    ax.bar_label(bars, labels=[f"{v:.3g}" for v in values], fontsize=7)
    ax.set_xticks(range(len(labels)), labels, fontsize=6)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)
