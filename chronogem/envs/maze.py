"""The 2-D continuous maze of the paper: a point in [-100, 100]^2 moved by (dx, dy) in [-1, 1]^2.

Walls are axis-aligned rectangles (the outer border is four more walls). A move whose straight segment
would enter a wall is not taken: the point stays where it is (``MazeConfig.collision="stay"``, the
default); ``"stop"`` instead moves it along the segment to just short of the wall; ``"slide"`` takes it
axis by axis, keeping the part along a wall's face (each part whole or not at all). No move ever crosses a
wall. The paper does not say which; the choice matters to ChronoGEM. Under "stop" every
blocked move lands on the same line just off the wall's face (on the point of a corner), so blocked
candidates pile up there. A smooth density model cannot see such a concentration, so it does not
down-weight it, and the population collapses onto walls and corners. Measured on the default layout at
N = 2048 (benchmarks/results/explore_maze_cpu/collision_study.md): under "stop" no run reached
the top-left room; under "stay" 4 of 6 did.

The default layout follows the paper's figure: a large start room on the right, a narrow corridor into a
second room at the bottom left, and a second narrow corridor up into the top-left room.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from chronogem import validate
from chronogem.envs.core import State, clip_actions, random_walk

Rect = tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max)

HALF_SIZE = 100.0
# The border as four slabs outside the square, so the border is handled like any other wall.
_BORDER: tuple[Rect, ...] = (
    (-2 * HALF_SIZE, -2 * HALF_SIZE, -HALF_SIZE, 2 * HALF_SIZE),
    (HALF_SIZE, -2 * HALF_SIZE, 2 * HALF_SIZE, 2 * HALF_SIZE),
    (-2 * HALF_SIZE, -2 * HALF_SIZE, 2 * HALF_SIZE, -HALF_SIZE),
    (-2 * HALF_SIZE, HALF_SIZE, 2 * HALF_SIZE, 2 * HALF_SIZE),
)

# Default layout. Start room: x in [10, 100], y in [-100, 100]. A 20-thick wall at x in [-10, 10] with
# corridor 1 (2 wide, 20 long) at y in [-90, -88] leads to room 2: x in [-100, -10], y in [-100, -5].
# A 10-thick wall at y in [-5, 5] with corridor 2 (2 wide, 10 long) at x in [-92, -90] leads to the
# top-left room: x in [-100, -10], y in [5, 100].
DEFAULT_WALLS: tuple[Rect, ...] = (
    (-10.0, -100.0, 10.0, -90.0),
    (-10.0, -88.0, 10.0, 100.0),
    (-100.0, -5.0, -92.0, 5.0),
    (-90.0, -5.0, -10.0, 5.0),
)
DEFAULT_ROOMS: tuple[tuple[str, Rect], ...] = (
    ("start", (10.0, -100.0, 100.0, 100.0)),
    ("second", (-100.0, -100.0, -10.0, -5.0)),
    ("top_left", (-100.0, 5.0, -10.0, 100.0)),
)
DEFAULT_START = (50.0, 0.0)

# A compact layout with the same structure (three 30 x 30 rooms, a 2-wide corridor 10 long, then one 6
# long), small enough for ChronoGEM to fill in a couple of hundred steps on a CPU:
# envs.make("maze", **COMPACT_LAYOUT).
COMPACT_LAYOUT = dict(
    walls=((-100.0, -100.0, -20.0, 100.0), (50.0, -100.0, 100.0, 100.0), (-20.0, -100.0, 50.0, -30.0),
           (-20.0, 36.0, 50.0, 100.0), (10.0, -28.0, 20.0, 36.0), (20.0, 0.0, 50.0, 36.0), (-18.0, 0.0, 10.0, 6.0)),
    rooms=(("start", (20.0, -30.0, 50.0, 0.0)), ("second", (-20.0, -30.0, 10.0, 0.0)),
           ("top_left", (-20.0, 6.0, 10.0, 36.0))),
    start=(35.0, -15.0),
)

# What a blocked move does (MazeConfig.collision).
COLLISIONS = ("stay", "stop", "slide")

# How far short of a wall a blocked move stops. Much larger than float32 rounding at |x| = 100
# (about 8e-6), so the stopped point is strictly outside the wall.
_BACKOFF = 1e-3


@dataclasses.dataclass(frozen=True)
class MazeConfig:
    """Layout and reset distribution of the maze."""

    walls: tuple[Rect, ...] = DEFAULT_WALLS
    """Axis-aligned wall rectangles (x_min, y_min, x_max, y_max) with min < max, inside [-100, 100]^2."""

    rooms: tuple[tuple[str, Rect], ...] | None = None
    """Named regions (name, (x_min, y_min, x_max, y_max)) inside [-100, 100]^2, used by metrics and tests
    (which room a point is in); () for none. None: the default layout's rooms (DEFAULT_ROOMS) with the
    default ``walls``, and no rooms with any other walls, whose rooms only the caller knows (``Maze.config``
    holds the resolved value)."""

    start: tuple[float, float] = DEFAULT_START
    """The reset point (x, y); it must lie in free space: strictly inside the square, in no wall."""

    start_noise: float = 0.0
    """Half-width of the uniform noise added to the start point at reset, >= 0 (0: every state starts at
    ``start``)."""

    collision: str = "stay"
    """What a move that would enter a wall does: "stay" (not taken: the point keeps its position), "stop"
    (go along it and stop just short of the wall; see the module docstring for why it is not the default)
    or "slide" (taken axis by axis, x then y, each part whole or not at all: the part along a wall's face
    is kept, so that a move into a wall slides along it)."""

    def __post_init__(self) -> None:
        validate.require(self, "walls", lambda v: all(_is_rect(w) for w in v),
                         "a sequence of (x_min, y_min, x_max, y_max) with min < max, inside [-100, 100]^2")
        validate.require(self, "rooms", lambda v: v is None or all(isinstance(n, str) and _is_rect(r) for n, r in v),
                         "a sequence of (name, (x_min, y_min, x_max, y_max)) with min < max, inside [-100, 100]^2")
        validate.require(self, "start", lambda v: len(v) == 2 and all(_is_number(c) for c in v),
                         "a point (x, y) of two finite numbers")
        validate.require(self, "start", lambda v: _in_free_space(v, self.walls),
                         "a point in free space, not inside a wall or outside the square (-100, 100)^2")
        validate.at_least(self, 0.0, "start_noise")
        validate.one_of(self, "collision", COLLISIONS)


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _is_rect(rect: object) -> bool:
    """(x_min, y_min, x_max, y_max) of finite numbers, min < max, inside the closed square."""
    if not (isinstance(rect, (tuple, list)) and len(rect) == 4 and all(_is_number(v) for v in rect)):
        return False
    x0, y0, x1, y1 = (float(v) for v in rect)
    return x0 < x1 and y0 < y1 and min(x0, y0) >= -HALF_SIZE and max(x1, y1) <= HALF_SIZE


def _in_free_space(point: tuple[float, float], walls: tuple[Rect, ...]) -> bool:
    """Strictly inside the square and outside every (closed) wall: the test ``Maze.in_wall`` makes."""
    x, y = (float(v) for v in point)
    if not (-HALF_SIZE < x < HALF_SIZE and -HALF_SIZE < y < HALF_SIZE):
        return False
    return not any(w[0] <= x <= w[2] and w[1] <= y <= w[3] for w in walls)


def _segment_entry(p: jax.Array, d: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """For segments p + t d, t in [0, 1] (p, d: (num, 2)) and closed boxes (lo, hi: (walls, 2)), the t at
    which each segment enters each box, +inf when it never does. Shape (num, walls)."""
    p = p[:, None, :]
    d = d[:, None, :]
    moving = d != 0.0
    safe_d = jnp.where(moving, d, 1.0)
    t0 = (lo - p) / safe_d
    t1 = (hi - p) / safe_d
    t_near = jnp.where(moving, jnp.minimum(t0, t1), -jnp.inf)
    t_far = jnp.where(moving, jnp.maximum(t0, t1), jnp.inf)
    # Walls are closed sets (``in_wall`` counts their boundary), so touching a face counts as entering:
    # a coordinate that does not move must lie inside the closed slab on that axis.
    inside_static = (p >= lo) & (p <= hi)
    blocked_static = (~moving) & (~inside_static)
    t_enter = jnp.max(t_near, axis=-1)
    t_exit = jnp.min(t_far, axis=-1)
    hits = (t_enter <= t_exit) & (t_exit >= 0.0) & (t_enter <= 1.0) & ~jnp.any(blocked_static, -1)
    return jnp.where(hits, jnp.maximum(t_enter, 0.0), jnp.inf)


class Maze:
    """The batched 2-D maze environment (see module docstring)."""

    name = "maze"
    obs_dim = 2
    action_dim = 2
    body_names = ("point",)
    engine = "jax"
    splits_batch = True  # pure JAX: XLA compiles its step

    def __init__(self, config: MazeConfig = MazeConfig()):
        walls = tuple(tuple(float(v) for v in w) for w in config.walls)  # MazeConfig checked them
        if config.rooms is None:
            config = dataclasses.replace(config, rooms=DEFAULT_ROOMS if walls == DEFAULT_WALLS else ())
        self.config = config
        self.walls = np.asarray(walls + _BORDER, np.float32).reshape(-1, 4)
        self.action_low = -np.ones(2, np.float32)
        self.action_high = np.ones(2, np.float32)

    def in_wall(self, pos: np.ndarray | jax.Array) -> jax.Array:
        """(num,) whether each point (num, 2) lies inside a wall (closed rectangles) or outside the square."""
        pos = jnp.asarray(pos)[:, None, :]
        lo, hi = self.walls[None, :, :2], self.walls[None, :, 2:]
        return jnp.any(jnp.all((pos >= lo) & (pos <= hi), axis=-1), axis=-1)

    def room_index(self, pos: np.ndarray | jax.Array) -> jax.Array:
        """(num,) index into ``config.rooms`` of the room holding each point, -1 for none (a corridor)."""
        if not self.config.rooms:
            return -jnp.ones(jnp.shape(pos)[0], jnp.int32)
        rects = jnp.asarray([r for _, r in self.config.rooms], jnp.float32)
        pos = jnp.asarray(pos)[:, None, :]
        inside = jnp.all((pos >= rects[None, :, :2]) & (pos <= rects[None, :, 2:]), axis=-1)
        return jnp.where(jnp.any(inside, -1), jnp.argmax(inside, -1), -1).astype(jnp.int32)

    def reset(self, key: jax.Array, num: int) -> State:
        start = jnp.broadcast_to(jnp.asarray(self.config.start, jnp.float32), (num, 2))
        if self.config.start_noise > 0.0:
            noise = self.config.start_noise
            start = start + jax.random.uniform(key, (num, 2), jnp.float32, -noise, noise)
            # A noisy start must not land in a wall: points that would are put back on the start point.
            start = jnp.where(self.in_wall(start)[:, None], jnp.asarray(self.config.start, jnp.float32), start)
        return State(physics={"pos": start}, obs=start)

    def move(self, pos: jax.Array, delta: jax.Array) -> jax.Array:
        """Move points (num, 2) by ``delta`` (num, 2) along the straight segment, stopping short of the
        first wall entered (or staying, ``MazeConfig.collision``). A move whose float32 end point rounds
        onto a wall's face is not taken: a segment that ends within rounding of a face (its exact end a
        fraction of an ulp outside) passes the segment test, but the rounded point lies on the closed
        wall, where every later move would count as entering it and the point would be stuck for good.
        Points that start free therefore stay free."""
        if self.config.collision == "slide":
            # A blocked move is taken axis by axis, x then y, each part whole or not at all: the part along a
            # wall's face is kept, the part into it dropped. Each part keeps the point free, as under "stay".
            whole, taken = self._move_or_stay(pos, delta)
            along_x, _ = self._move_or_stay(pos, delta * jnp.asarray([1.0, 0.0], delta.dtype))
            by_axes, _ = self._move_or_stay(along_x, delta * jnp.asarray([0.0, 1.0], delta.dtype))
            return jnp.where(taken[:, None], whole, by_axes)
        if self.config.collision == "stay":
            return self._move_or_stay(pos, delta)[0]
        walls = jnp.asarray(self.walls)
        t_hit = jnp.min(_segment_entry(pos, delta, walls[:, :2], walls[:, 2:]), axis=-1)
        backoff = _BACKOFF / jnp.maximum(jnp.linalg.norm(delta, axis=-1), 1e-12)
        t = jnp.where(jnp.isinf(t_hit), 1.0, jnp.clip(t_hit - backoff, 0.0, 1.0))
        end = pos + t[:, None] * delta
        return jnp.where(self.in_wall(end)[:, None], pos, end)

    def _move_or_stay(self, pos: jax.Array, delta: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The "stay" rule: (num, 2) ``pos + delta`` where the straight segment enters no wall and its
        float32 end is free, else ``pos``; and (num,) whether the move was taken."""
        walls = jnp.asarray(self.walls)
        t_hit = jnp.min(_segment_entry(pos, delta, walls[:, :2], walls[:, 2:]), axis=-1)
        end = pos + delta
        taken = jnp.isinf(t_hit) & ~self.in_wall(end)
        return jnp.where(taken[:, None], end, pos), taken

    def step(self, state: State, action: jax.Array) -> State:
        action = clip_actions(self, action)
        pos = self.move(state.physics["pos"], action)
        return State(physics={"pos": pos}, obs=pos)

    def observe(self, state: State) -> jax.Array:
        return state.obs

    def root_xy(self, state: State) -> jax.Array:
        return state.physics["pos"]

    coordinate_names = ("x", "y")

    def coordinates(self, physics: dict) -> jax.Array:
        return jnp.asarray(physics["pos"])

    velocity_dim = 0  # the point moves by its action alone: nothing to observe beside its position

    def velocities(self, physics: dict) -> jax.Array:
        pos = jnp.asarray(physics["pos"])
        return jnp.zeros((pos.shape[0], 0), pos.dtype)

    def torso_height(self, state: State) -> jax.Array:
        return jnp.zeros(state.num, jnp.float32)

    def free_cell_mask(self, cell: float = 2.0) -> np.ndarray:
        """(cells, cells) boolean mask over a grid of ``cell``-sized squares covering [-100, 100]^2, true
        where the cell's centre is free space (the grid the coverage metrics count on)."""
        n = int(round(2 * HALF_SIZE / cell))
        centres = -HALF_SIZE + cell * (np.arange(n) + 0.5)
        xx, yy = np.meshgrid(centres, centres, indexing="ij")
        pts = np.stack([xx.ravel(), yy.ravel()], -1).astype(np.float32)
        return ~np.asarray(self.in_wall(pts)).reshape(n, n)

    def room_shares(self, points: Any, corridor: bool = False) -> dict[str, float]:
        """The share of ``points`` (n, 2) in each named room ({name: share}); with ``corridor`` also the
        share in no room, under "corridor" (then the shares sum to 1)."""
        rooms = np.asarray(self.room_index(jnp.asarray(points, jnp.float32)))
        out = {name: float(np.mean(rooms == i)) for i, (name, _) in enumerate(self.config.rooms)}
        if corridor:
            out["corridor"] = float(np.mean(rooms == -1))
        return out

    def uniform_room_shares(self, cell: float = 0.5) -> dict[str, float]:
        """The share of each room in a uniform spread over the free space ({name: share}, summing to 1):
        the free cells of ``free_cell_mask(cell)`` counted by the room holding their centre, corridors (in
        no room) left out, so that they compare with a population's room shares."""
        free = self.free_cell_mask(cell)
        centres = -HALF_SIZE + cell * (np.arange(free.shape[0]) + 0.5)
        xx, yy = np.meshgrid(centres, centres, indexing="ij")
        rooms = np.asarray(self.room_index(np.stack([xx[free], yy[free]], -1).astype(np.float32)))
        counts = np.array([np.sum(rooms == i) for i in range(len(self.config.rooms))], dtype=float)
        if counts.sum() == 0:
            raise ValueError("uniform_room_shares: the layout has no free cell inside a room")
        return {name: float(c / counts.sum()) for (name, _), c in zip(self.config.rooms, counts)}


def random_walk_room_fractions(env: Maze, key: jax.Array, num: int, steps: int) -> dict[str, float]:
    """Fraction of ``num`` uniform random walkers of ``steps`` steps (``envs.random_walk``) that end in each
    named room (and in no room, under "corridor")."""
    final = jax.jit(lambda k: random_walk(env, k, num, steps)[-1])(key)  # the maze observes its point
    return env.room_shares(final, corridor=True)
