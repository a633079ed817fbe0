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
from chronogem.envs.core import State
from chronogem.envs.maze import COLLISIONS, DEFAULT_ROOMS, DEFAULT_WALLS, Maze, MazeConfig

MAZE = Maze()
RULES = {c: MAZE if c == MAZE.config.collision else Maze(MazeConfig(collision=c)) for c in COLLISIONS}
_MOVES = {c: jax.jit(m.move) for c, m in RULES.items()}
_move = _MOVES[MAZE.config.collision]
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


def _check_move(x: float, y: float, dx: float, dy: float, collision: str) -> None:
    p = np.asarray([[x, y]], np.float32)
    if bool(MAZE.in_wall(p)[0]):
        return  # only free points are states of the maze
    d = np.asarray([[dx, dy]], np.float32)
    q = np.asarray(_MOVES[collision](p, d))
    assert not bool(MAZE.in_wall(q)[0]), f"{p} + ({dx}, {dy}) landed in a wall at {q}"
    p64, q64 = p[0].astype(np.float64), q[0].astype(np.float64)
    if collision == "slide":  # the straight segment, or the two parts, x then y
        corner = np.asarray([q64[0], p64[1]])
        assert not _segment_touches_wall(p64, q64) or not (
            _segment_touches_wall(p64, corner) or _segment_touches_wall(corner, q64)), (p, d, q)
        each_part_whole_or_none = all(np.isclose(q[0, i], p[0, i], atol=1e-6)
                                      or np.isclose(q[0, i], p[0, i] + d[0, i], atol=1e-6) for i in range(2))
        assert np.allclose(q, p + d, atol=1e-6) or each_part_whole_or_none, (p, d, q)
    else:
        assert not _segment_touches_wall(p64, q64)
    assert np.all(np.abs(q - p) <= np.abs([dx, dy]) + 1e-5)  # never moves further than asked
    if collision == "stay":  # all or nothing: the whole move, or none of it
        assert np.array_equal(q, p) or np.allclose(q, p + d, atol=1e-6), (p, d, q)


@pytest.mark.parametrize("collision", COLLISIONS)
@settings(max_examples=300, deadline=None)
@given(x=coord, y=coord, dx=unit, dy=unit)
def test_a_move_never_crosses_a_wall(collision: str, x: float, y: float, dx: float, dy: float) -> None:
    _check_move(x, y, dx, dy, collision)


@pytest.mark.parametrize("collision", COLLISIONS)
@settings(max_examples=300, deadline=None)
@given(p=near_wall_point(), dx=unit, dy=unit)
def test_a_move_near_a_wall_never_crosses_it(collision: str, p: tuple[float, float], dx: float, dy: float) -> None:
    _check_move(p[0], p[1], dx, dy, collision)


@pytest.mark.parametrize("collision", COLLISIONS)
def test_a_move_along_a_wall_face_into_its_corner_stops(collision: str) -> None:
    """Found by the property test: from the corridor's mouth (-10, -89), on the plane of the wall's face,
    a move up must stop short of the wall's corner at (-10, -88) (or, under "stay", not be taken)."""
    _check_move(-10.0, -89.0, 0.0, 1.0, collision)
    _check_move(10.0, -89.0, 0.0, -1.0, collision)


# Free points a fraction of an ulp off a wall face, with a move that rounds onto it: (point, move).
# The right face x = 10 of the wall at x in [-10, 10] (from the start room), and the top face y = 5 of the
# wall at y in [-5, 5] (from the top-left room).
_ULP10, _ULP5 = float(np.spacing(np.float32(10.0))), float(np.spacing(np.float32(5.0)))
_ONTO_A_FACE = [((10.0 + _ULP10, 0.0), (-0.75 * _ULP10, 0.0)), ((-50.0, 5.0 + _ULP5), (0.0, -0.75 * _ULP5))]


@pytest.mark.parametrize("collision", COLLISIONS)
@pytest.mark.parametrize("point, delta", _ONTO_A_FACE)
def test_a_move_that_rounds_onto_a_wall_face_is_not_taken(collision: str, point, delta) -> None:
    """The exact end point lies a quarter ulp outside the wall, so the segment test lets the move through,
    but float32 rounds it onto the (closed) face; from there every move counts as entering the wall and the
    point would never move again. The move is not taken, and the next move away is."""
    p, d = np.asarray([point], np.float32), np.asarray([delta], np.float32)
    assert not bool(MAZE.in_wall(p)[0]) and bool(MAZE.in_wall(p + d)[0])  # the case: p free, p + d on the face
    q = np.asarray(_MOVES[collision](p, d))
    np.testing.assert_array_equal(q, p)
    away = -np.sign(d) * 0.5 + np.asarray([[0.0, 0.3]] if d[0, 0] else [[0.3, 0.0]], np.float32)
    np.testing.assert_allclose(np.asarray(_MOVES[collision](q, away.astype(np.float32))), q + away, atol=1e-5)


@pytest.mark.parametrize("collision", COLLISIONS)
def test_points_within_ulps_of_every_face_stay_free(collision: str) -> None:
    """Every face of every wall: 2,000 free points 1 to 4 ulps off it, each moved towards it by 0 to 5 ulps
    (and sideways by up to 1): none ends inside a wall."""
    rng = np.random.default_rng(0)
    points, moves = [], []
    for x0, y0, x1, y1 in np.asarray(MAZE.walls, np.float64):
        for axis, face, outward in ((0, x0, -1), (0, x1, 1), (1, y0, -1), (1, y1, 1)):
            if abs(face) >= 100.0:
                continue  # the border's inner faces are the square's edges; the others are outside
            n = 2000
            ulp = float(np.spacing(np.float32(abs(face))))
            along = rng.uniform(*((y0, y1) if axis == 0 else (x0, x1)), n).clip(-99.0, 99.0)
            p = np.empty((n, 2), np.float32)
            p[:, axis] = face + outward * ulp * rng.integers(1, 5, n)
            p[:, 1 - axis] = along
            d = np.empty((n, 2), np.float32)
            d[:, axis] = -outward * ulp * rng.uniform(0.0, 5.0, n)
            d[:, 1 - axis] = rng.uniform(-1.0, 1.0, n) * (rng.random(n) < 0.5)
            free = ~np.asarray(MAZE.in_wall(p))
            points.append(p[free])
            moves.append(d[free])
    p, d = np.concatenate(points), np.concatenate(moves)
    assert len(p) > 10_000
    q = np.asarray(_MOVES[collision](p, d))
    assert not np.asarray(MAZE.in_wall(q)).any()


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


@pytest.mark.parametrize("collision", COLLISIONS)
def test_walls_block_a_straight_dash(collision: str) -> None:
    """Heading straight left from the start (steps of 1) hits the 20-unit wall: "stop" ends just short of
    it, "stay" at the last point from which a whole step still fits (x = 11: the wall's face is closed)."""
    end = _scripted_path(RULES[collision], [(-50.0, 0.0)], max_steps=200)
    if collision == "stop":
        assert 10.0 < end[0] < 10.01 and abs(end[1]) < 1e-4
    else:
        assert end[0] == pytest.approx(11.0, abs=1e-4) and abs(end[1]) < 1e-4


def test_a_move_into_a_wall_slides_along_it_under_slide() -> None:
    """Closed form: pushing down-left into the 20-unit wall's face keeps the downward part; a push into a
    corner keeps nothing; a free move is the whole move, as under the other rules."""
    p = np.asarray([[11.0, -80.0], [11.0, 0.0], [-99.5, -99.5], [50.0, 0.0]], np.float32)
    d = np.asarray([[-1.0, -1.0], [-1.0, 0.5], [-1.0, -1.0], [0.3, -0.7]], np.float32)
    q = np.asarray(_MOVES["slide"](p, d))
    np.testing.assert_allclose(q, [[11.0, -81.0], [11.0, 0.5], [-99.5, -99.5], [50.3, -0.7]], atol=1e-5)
    np.testing.assert_allclose(np.asarray(_MOVES["stay"](p, d))[:3], p[:3])  # "stay" takes none of them


def test_one_push_down_left_reaches_the_second_room_under_slide() -> None:
    """The same action (-1, -1) from the 20-unit wall's face, 150 times: under "slide" the point slides down
    the face, into the corridor and through it into the second room; under "stay" it never moves."""
    ends = {}
    for rule in ("slide", "stay"):
        s = State(physics={"pos": jnp.asarray([[11.0, -80.0]], jnp.float32)}, obs=jnp.zeros((1, 2)))
        step = jax.jit(RULES[rule].step)
        for _ in range(150):
            s = step(s, jnp.asarray([[-1.0, -1.0]], jnp.float32))
        ends[rule] = np.asarray(s.physics["pos"])
    assert MAZE.config.rooms[int(MAZE.room_index(ends["slide"])[0])][0] == "second"
    np.testing.assert_array_equal(ends["stay"], [[11.0, -80.0]])


def test_random_walk_rarely_leaves_the_start_room() -> None:
    """1000 uniform random steps from the start: the walkers stay in the start room (the measured
    fraction is recorded by studies/maze_random_walk.py)."""
    from chronogem.envs.maze import random_walk_room_fractions

    fractions = random_walk_room_fractions(MAZE, jax.random.key(0), num=1024, steps=1000)
    assert fractions["start"] >= 0.99
    assert fractions["top_left"] == 0.0


def test_user_layout_and_bad_layouts() -> None:
    env = envs.make("maze", walls=((-1.0, -100.0, 1.0, 100.0),), rooms=(), start=(-50.0, 0.0))
    s = jax.jit(env.step)(env.reset(jax.random.key(0), 2), jnp.ones((2, 2)))
    np.testing.assert_allclose(s.obs, [[-49.0, 1.0]] * 2)
    assert env.config.rooms == () and (np.asarray(env.room_index(s.obs)) == -1).all()
    with pytest.raises(ValueError, match="inside a wall"):
        Maze(MazeConfig(start=(0.0, 0.0)))
    with pytest.raises(ValueError, match="min < max"):
        Maze(MazeConfig(walls=((1.0, 0.0, 0.0, 1.0),)))
    with pytest.raises(ValueError, match="collision"):
        Maze(MazeConfig(collision="bounce"))


def test_noisy_start_stays_free() -> None:
    env = envs.make("maze", start=(11.0, 0.0), start_noise=3.0)
    s = env.reset(jax.random.key(1), 4096)
    assert not bool(np.any(np.asarray(env.in_wall(s.obs))))
    assert float(jnp.std(s.obs[:, 1])) > 1.0


def test_the_registry_builds_the_default_maze_and_its_overrides() -> None:
    env = compiled_env("maze").env
    assert isinstance(env, Maze) and env.config.collision == "stay" and env.config.walls == DEFAULT_WALLS
    np.testing.assert_array_equal(np.asarray(env.reset(jax.random.key(0), 2).obs), [[50.0, 0.0], [50.0, 0.0]])
    assert envs.make("maze", collision="stop").config.collision == "stop"


def test_rooms_belong_to_their_layout() -> None:
    """Without ``rooms``, the default walls come with the default rooms and any other walls with none (not
    the default layout's, which would name regions of another maze); given rooms are kept."""
    assert Maze().config.rooms == DEFAULT_ROOMS
    assert Maze(MazeConfig(walls=tuple(list(w) for w in DEFAULT_WALLS))).config.rooms == DEFAULT_ROOMS
    custom = envs.make("maze", walls=((-1.0, -100.0, 1.0, 100.0),), start=(-50.0, 0.0))
    assert custom.config.rooms == ()
    # (60, 0) is in the default layout's start room, and nowhere named in this one
    assert int(Maze().room_index(np.asarray([[60.0, 0.0]], np.float32))[0]) == 0
    assert int(custom.room_index(np.asarray([[60.0, 0.0]], np.float32))[0]) == -1
    named = envs.make("maze", walls=((-1.0, -100.0, 1.0, 100.0),), start=(-50.0, 0.0),
                      rooms=(("left", (-100.0, -100.0, -1.0, 100.0)),))
    assert int(named.room_index(np.asarray([[-50.0, 0.0]], np.float32))[0]) == 0



def test_uniform_room_shares_are_the_free_rooms_areas() -> None:
    """Closed forms: the compact layout's three free 30 x 30 rooms share a third each; on the default layout
    each room's share is its free cells over the rooms' free cells (counted here with numpy rectangles, not
    the env's room_index), summing to 1 with the corridors left out."""
    from chronogem.envs.maze import COMPACT_LAYOUT

    compact = envs.make("maze", **COMPACT_LAYOUT).uniform_room_shares()
    assert compact == pytest.approx({"start": 1 / 3, "second": 1 / 3, "top_left": 1 / 3}, abs=1e-3)
    env = envs.make("maze")
    free = env.free_cell_mask(1.0)
    c = -100 + np.arange(free.shape[0]) + 0.5
    cells = {name: int((free & (c[:, None] >= x0) & (c[:, None] <= x1) & (c[None, :] >= y0) & (c[None, :] <= y1)).sum())
             for name, (x0, y0, x1, y1) in env.config.rooms}
    expected = {name: n / sum(cells.values()) for name, n in cells.items()}
    assert env.uniform_room_shares(1.0) == pytest.approx(expected, rel=1e-9)
