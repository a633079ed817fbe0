"""The maze: moves never cross walls (property test), the top-left room is reachable, and a random
walk stays in the start room."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compiled_env
from hypothesis import given, settings
from hypothesis import strategies as st

from chronogem import envs
from chronogem.envs.maze import Maze, MazeConfig

MAZE = Maze()
_move = jax.jit(MAZE.move)
_WALLS = np.asarray(MAZE.walls, np.float64)


def _segment_touches_wall(p: np.ndarray, q: np.ndarray, samples: int = 2001) -> bool:
    """Independent check by dense sampling: does the segment p -> q pass through a wall's interior?"""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    pts = p[None] + t * (q - p)[None]
    lo, hi = _WALLS[None, :, :2], _WALLS[None, :, 2:]
    inside = np.all((pts[:, None] > lo) & (pts[:, None] < hi), axis=-1)
    return bool(inside.any())


coord = st.floats(-100.0, 100.0, allow_nan=False, width=32)
unit = st.floats(-1.0, 1.0, allow_nan=False, width=32)


@st.composite
def near_wall_point(draw: st.DrawFn) -> tuple[float, float]:
    """A point within 1.5 units of a random wall's boundary: where crossing bugs live."""
    w = _WALLS[draw(st.integers(0, len(_WALLS) - 1))]
    side = draw(st.integers(0, 3))
    along = draw(st.floats(0.0, 1.0))
    off = draw(st.floats(-1.5, 1.5, allow_nan=False))
    if side < 2:
        x = w[0] + off if side == 0 else w[2] + off
        y = w[1] + along * (w[3] - w[1])
    else:
        y = w[1] + off if side == 2 else w[3] + off
        x = w[0] + along * (w[2] - w[0])
    return float(np.clip(x, -100, 100)), float(np.clip(y, -100, 100))


def _check_move(x: float, y: float, dx: float, dy: float) -> None:
    p = np.asarray([[x, y]], np.float32)
    if bool(MAZE.in_wall(p)[0]):
        return  # only free points are states of the maze
    q = np.asarray(_move(p, np.asarray([[dx, dy]], np.float32)))
    assert not bool(MAZE.in_wall(q)[0]), f"{p} + ({dx}, {dy}) landed in a wall at {q}"
    assert not _segment_touches_wall(p[0].astype(np.float64), q[0].astype(np.float64))
    assert np.all(np.abs(q - p) <= np.abs([dx, dy]) + 1e-5)  # never moves further than asked


@settings(max_examples=300, deadline=None)
@given(coord, coord, unit, unit)
def test_a_move_never_crosses_a_wall(x: float, y: float, dx: float, dy: float) -> None:
    _check_move(x, y, dx, dy)


@settings(max_examples=300, deadline=None)
@given(near_wall_point(), unit, unit)
def test_a_move_near_a_wall_never_crosses_it(p: tuple[float, float], dx: float, dy: float) -> None:
    _check_move(p[0], p[1], dx, dy)


def test_a_move_along_a_wall_face_into_its_corner_stops() -> None:
    """Found by the property test: from the corridor's mouth (-10, -89), on the plane of the wall's face,
    a move up must stop short of the wall's corner at (-10, -88)."""
    _check_move(-10.0, -89.0, 0.0, 1.0)
    _check_move(10.0, -89.0, 0.0, -1.0)


def test_free_moves_are_exact() -> None:
    p = np.asarray([[50.0, 0.0], [-50.0, 50.0]], np.float32)
    d = np.asarray([[0.3, -0.7], [-1.0, 1.0]], np.float32)
    np.testing.assert_allclose(_move(p, d), p + d, atol=1e-6)


def _scripted_path(env: Maze, waypoints: list[tuple[float, float]], max_steps: int = 2000) -> np.ndarray:
    step = jax.jit(env.step)
    s = env.reset(jax.random.key(0), 1)
    for wp in waypoints:
        for _ in range(max_steps):
            delta = np.asarray(wp, np.float32) - np.asarray(s.obs[0])
            if np.abs(delta).max() < 0.5:
                break
            s = step(s, np.clip(delta, -1, 1)[None])
    return np.asarray(s.obs[0])


def test_top_left_room_is_reachable() -> None:
    waypoints = [(12.0, -89.0), (-12.0, -89.0), (-91.0, -12.0), (-91.0, 12.0), (-50.0, 50.0)]
    end = _scripted_path(MAZE, waypoints)
    assert np.abs(end - np.asarray([-50.0, 50.0])).max() < 0.5
    assert MAZE.config.rooms[int(MAZE.room_index(end[None])[0])][0] == "top_left"


def test_walls_block_a_straight_dash() -> None:
    """Heading straight left from the start hits the 20-unit wall and stops just short of it."""
    end = _scripted_path(MAZE, [(-50.0, 0.0)], max_steps=200)
    assert 10.0 < end[0] < 10.01 and abs(end[1]) < 1e-4


def test_random_walk_rarely_leaves_the_start_room() -> None:
    """1000 uniform random steps from the start: the walkers stay in the start room (the measured
    fraction is recorded by benchmarks/maze_random_walk.py)."""
    from chronogem.envs.maze import random_walk_room_fractions

    fractions = random_walk_room_fractions(MAZE, jax.random.key(0), num=1024, steps=1000)
    assert fractions["start"] >= 0.99
    assert fractions["top_left"] == 0.0


def test_user_layout_and_bad_layouts() -> None:
    env = envs.make("maze", walls=((-1.0, -100.0, 1.0, 100.0),), rooms=(), start=(-50.0, 0.0))
    s = jax.jit(env.step)(env.reset(jax.random.key(0), 2), jnp.ones((2, 2)))
    np.testing.assert_allclose(s.obs, [[-49.0, 1.0]] * 2)
    with pytest.raises(ValueError, match="inside a wall"):
        Maze(MazeConfig(start=(0.0, 0.0)))
    with pytest.raises(ValueError, match="min < max"):
        Maze(MazeConfig(walls=((1.0, 0.0, 0.0, 1.0),)))


def test_noisy_start_stays_free() -> None:
    env = envs.make("maze", start=(11.0, 0.0), start_noise=3.0)
    s = env.reset(jax.random.key(1), 4096)
    assert not bool(np.any(np.asarray(env.in_wall(s.obs))))
    assert float(jnp.std(s.obs[:, 1])) > 1.0


def test_the_maze_is_in_the_registry() -> None:
    assert isinstance(compiled_env("maze").env, Maze)
