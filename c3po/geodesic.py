"""Shortest-path distances around a maze's walls, in torch, for C3PO's reward on the maze.

The straight-line reward -||b - g||^2 is a dead end for a goal behind a wall: the greedy approach ends on the
wall's near face, level with the goal (``benchmarks/results/c3po_maze_cpu_2026-12-24/``). The length of the
shortest wall-free path from b to g instead falls along the way through the corridors.

Among axis-aligned rectangular walls a shortest path is a polyline that bends only at wall corners. Each
corner is moved ``margin`` out of its wall along the diagonal (so that a path through it passes clear of
both faces, a 2-wide corridor included), those in free space are the graph's vertices, two vertices are
joined where the segment between them enters no wall, and Floyd-Warshall gives the vertex-to-vertex
lengths once. A query is then the straight segment where it is free, else the best of
|b - u| + D(u, v) + |v - g| over the vertices u seen from b and v seen from g: (num, V, V) tensor work, no
host synchronisation, so it runs inside the collector's step on any device.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from chronogem.envs.maze import HALF_SIZE

# A point no vertex sees (it cannot happen in free space; it can for a point inside a wall): its path
# length is capped here, four times the square's diagonal, so that a reward stays finite.
UNREACHABLE = 4 * 2 * HALF_SIZE * 2**0.5


def segments_blocked(p: Tensor, q: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """(...,) whether each segment p -> q (p, q: (..., 2), broadcast) meets a closed box (lo, hi: (W, 2)):
    the slab test, touching a face counting as meeting it, as the maze's moves count it (the torch side of
    ``chronogem.envs.maze``'s JAX ``_segment_entry``: the reward is computed on the learner's device)."""
    p, q = torch.broadcast_tensors(p, q)
    d = (q - p)[..., None, :]
    p = p[..., None, :]
    moving = d.abs() > 1e-9
    safe = torch.where(moving, d, torch.ones_like(d))
    t0, t1 = (lo - p) / safe, (hi - p) / safe
    near = torch.where(moving, torch.minimum(t0, t1), torch.full_like(t0, -torch.inf))
    far = torch.where(moving, torch.maximum(t0, t1), torch.full_like(t0, torch.inf))
    outside = ~moving & ((p < lo) | (p > hi))  # a coordinate that does not move, outside that slab
    enter, leave = near.amax(-1), far.amin(-1)
    hit = (enter <= leave) & (leave >= 0.0) & (enter <= 1.0) & ~outside.any(-1)
    return hit.any(-1)


def corner_vertices(walls: np.ndarray, margin: float) -> np.ndarray:
    """(V, 2) the walls' corners moved ``margin`` diagonally out of their wall, those strictly inside the
    maze's square and in no (closed) wall."""
    walls = np.asarray(walls, np.float64).reshape(-1, 4)
    corners = np.concatenate([np.stack([walls[:, 0] - margin, walls[:, 1] - margin], 1),
                              np.stack([walls[:, 2] + margin, walls[:, 1] - margin], 1),
                              np.stack([walls[:, 0] - margin, walls[:, 3] + margin], 1),
                              np.stack([walls[:, 2] + margin, walls[:, 3] + margin], 1)])
    inside = np.all(np.abs(corners) < HALF_SIZE, 1)
    in_wall = np.any(np.all((corners[:, None, :] >= walls[None, :, :2]) & (corners[:, None, :] <= walls[None, :, 2:]),
                            -1), 1)
    return corners[inside & ~in_wall]


class Geodesic:
    """(num,) shortest wall-free path lengths between points (num, 2) and goals (num, 2) among ``walls``
    (W, 4) rectangles (x_min, y_min, x_max, y_max), e.g. ``Maze.walls``; see the module docstring.

    ``margin`` is how far out of its wall each corner vertex sits (less than half the narrowest corridor,
    so that the vertices of a corridor's two sides stay apart). Lengths are exact for paths bending at the
    moved corners: up to about 2 * margin per bend longer than the true shortest path."""

    def __init__(self, walls: np.ndarray, margin: float = 0.5, device: torch.device | str | None = None):
        if not margin > 0:
            raise ValueError(f"Geodesic: margin must be > 0, got {margin}")
        walls = np.asarray(walls, np.float32).reshape(-1, 4)
        self.lo = torch.as_tensor(walls[:, :2], device=device)
        self.hi = torch.as_tensor(walls[:, 2:], device=device)
        self.vertices = torch.as_tensor(corner_vertices(walls, margin), dtype=torch.float32, device=device)
        self.between = self._all_pairs()
        """(V, V) shortest wall-free path lengths between the vertices (inf: not connected)."""

    def _all_pairs(self) -> Tensor:
        v = self.vertices
        seen = ~segments_blocked(v[:, None, :], v[None, :, :], self.lo, self.hi)
        dist = torch.where(seen, torch.cdist(v, v), torch.full((len(v), len(v)), torch.inf, device=v.device))
        dist.fill_diagonal_(0.0)
        for k in range(len(v)):  # Floyd-Warshall: V is the walls' corners, a few dozen
            dist = torch.minimum(dist, dist[:, k:k + 1] + dist[k:k + 1, :])
        return dist

    def _to_vertices(self, points: Tensor) -> Tensor:
        """(num, V) straight lengths from each point to each vertex it sees, inf to those it does not."""
        seen = ~segments_blocked(points[:, None, :], self.vertices[None, :, :], self.lo, self.hi)
        length = torch.linalg.vector_norm(points[:, None, :] - self.vertices[None, :, :], dim=-1)
        return torch.where(seen, length, torch.full_like(length, torch.inf))

    def __call__(self, points: Tensor, goals: Tensor) -> Tensor:
        if points.ndim != 2 or points.shape[-1] != 2 or goals.shape != points.shape:
            raise ValueError(f"Geodesic: points and goals must both have shape (num, 2), got "
                             f"{tuple(points.shape)} and {tuple(goals.shape)}")
        points, goals = points.float(), goals.float()
        direct = torch.linalg.vector_norm(goals - points, dim=-1)
        free = ~segments_blocked(points, goals, self.lo, self.hi)
        if len(self.vertices) == 0:
            return torch.where(free, direct, torch.full_like(direct, UNREACHABLE))
        via = (self._to_vertices(points)[:, :, None] + self.between[None] + self._to_vertices(goals)[:, None, :])
        via = via.flatten(1).amin(-1)
        return torch.where(free, direct, via).clamp(max=UNREACHABLE)


__all__ = ["Geodesic", "UNREACHABLE", "corner_vertices", "segments_blocked"]
