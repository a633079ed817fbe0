"""The maze's shortest paths around its walls (``c3po.geodesic``): closed forms on the default layout,
properties on random points, and the reward that uses them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import c3po
from c3po.geodesic import Geodesic, corner_vertices, segments_blocked
from c3po.goals import goal_reward
from chronogem import envs
from chronogem.envs.maze import COMPACT_LAYOUT


@pytest.fixture(scope="module")
def maze():
    return envs.make("maze")


@pytest.fixture(scope="module")
def geodesic(maze):
    return Geodesic(maze.walls)


def test_segments_blocked_by_closed_boxes() -> None:
    lo, hi = torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 1.0]])
    p = torch.tensor([[-1.0, 0.5], [-1.0, 2.0], [-1.0, 1.0], [0.5, -1.0], [-1.0, -1.0], [2.0, 2.0], [0.5, 0.5]])
    q = torch.tensor([[2.0, 0.5], [2.0, 2.0], [2.0, 1.0], [0.5, -0.5], [2.0, 2.0], [3.0, 3.0], [0.5, 0.5]])
    # through; above; along the top face (touching counts); short of it; the diagonal; beyond; inside
    assert segments_blocked(p, q, lo, hi).tolist() == [True, False, True, False, True, False, True]


def test_the_default_maze_vertices_are_its_corridor_mouths(maze) -> None:
    v = {tuple(map(float, c)) for c in corner_vertices(maze.walls, 0.5)}
    # corridor 1 (y in [-90, -88] through x in [-10, 10]) and corridor 2 (x in [-92, -90] through y in [-5, 5])
    assert {(10.5, -88.5), (-10.5, -88.5), (10.5, -89.5), (-10.5, -89.5)} <= v
    assert {(-90.5, -5.5), (-90.5, 5.5), (-91.5, -5.5), (-91.5, 5.5)} <= v
    assert len(v) == 8  # every other corner lies in a wall or outside the square


def test_paths_through_the_corridors_match_their_closed_forms(geodesic) -> None:
    start, second, top_left = (50.0, 0.0), (-50.0, -50.0), (-50.0, 50.0)
    to_second = math.dist(start, (10.5, -88.5)) + 21.0 + math.dist((-10.5, -88.5), second)
    second_to_top = math.dist(second, (-90.5, -5.5)) + 11.0 + math.dist((-90.5, 5.5), top_left)
    got = geodesic(torch.tensor([start, second, start]), torch.tensor([second, top_left, (60.0, 10.0)]))
    torch.testing.assert_close(got, torch.tensor([to_second, second_to_top, math.dist(start, (60.0, 10.0))]))


def test_lengths_are_symmetric_at_least_straight_and_straight_in_sight(maze, geodesic) -> None:
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(4000, 2, generator=g) * 199.0 - 99.5
    pts = pts[~torch.as_tensor(np.array(maze.in_wall(pts.numpy())))][:1000]
    a, b = pts[: len(pts) // 2], pts[len(pts) // 2: 2 * (len(pts) // 2)]
    forth, back, straight = geodesic(a, b), geodesic(b, a), torch.linalg.vector_norm(a - b, dim=-1)
    torch.testing.assert_close(forth, back, rtol=1e-5, atol=1e-3)
    assert bool((forth >= straight - 1e-3).all())
    seen = ~segments_blocked(a, b, geodesic.lo, geodesic.hi)
    torch.testing.assert_close(forth[seen], straight[seen])
    assert 0 < int(seen.sum()) < len(a) and bool((forth[~seen] > straight[~seen]).all())


def test_a_compact_maze_chains_both_corridors() -> None:
    walls = envs.make("maze", **COMPACT_LAYOUT).walls
    geo = Geodesic(walls)
    start, top_left = torch.tensor([[35.0, -15.0]]), torch.tensor([[-5.0, 20.0]])
    d = float(geo(start, top_left)[0])
    assert math.isfinite(d) and d > float(torch.linalg.vector_norm(start - top_left)) + 10.0


def test_bad_input_is_refused(geodesic) -> None:
    with pytest.raises(ValueError, match="shape"):
        geodesic(torch.zeros(3, 2), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="margin"):
        Geodesic(np.zeros((1, 4)), margin=0.0)


def test_the_reward_takes_the_path_and_success_stays_straight(maze, geodesic) -> None:
    layout = c3po.goal_layout(maze)
    point, goal = torch.tensor([[11.0, -50.0]]), torch.tensor([[-11.0, -50.0]])  # either side of the wall
    next_obs = torch.cat([point, goal], -1)
    eps = torch.tensor(1000.0)
    straight, _, _ = goal_reward(next_obs, layout, eps)
    reward, success, distance = goal_reward(next_obs, layout, eps, reward_distance=geodesic)
    assert float(straight[0]) == pytest.approx(-22.0**2)
    assert float(reward[0]) == pytest.approx(-float(geodesic(point, goal)[0])) and float(reward[0]) < -80.0
    assert bool(success[0]) and float(distance[0]) == pytest.approx(22.0**2)  # 484 < eps: straight success
    with pytest.raises(ValueError, match="one body"):
        c3po.GoalTask(envs.make("hopper"), np.zeros((2, 12), np.float32), eps, reward_distance=geodesic)


def test_a_path_reward_needs_walls_and_a_known_name(tmp_path) -> None:
    from c3po.config import with_settings
    from c3po.train import Trainer
    from tests.test_c3po import TINY, _goal_file

    goals = _goal_file(str(tmp_path / "hopper.npz"), env="hopper")
    with pytest.raises(ValueError, match="hopper has no walls"):
        Trainer("hopper", goals, str(tmp_path / "run"), with_settings(TINY, reward_distance="path"))
    with pytest.raises(ValueError, match="reward_distance"):
        with_settings(TINY, reward_distance="geodesic")
