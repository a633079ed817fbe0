"""ChronoGEM explores the maze through its corridors; a random walk with as many interactions does not.

CPU-sized: the compact layout (same structure as the default, rooms 30 x 30); the default layout at full
size is the `chronogem explore` main job, recorded under benchmarks/results/.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from chronogem import envs
from chronogem.envs.maze import COMPACT_LAYOUT, random_walk_room_fractions
from chronogem.explorer import Explorer, ExplorerConfig
from chronogem.metrics import free_space_coverage

# Fitted close to convergence each step (8 epochs) and tempered (density^-0.5): measured on this layout,
# 1 epoch swings the population into one room and temperature 1 piles it up along the walls
# (benchmarks/results/maze_explorer_study.md). The zuko NSF (same size) takes 120 s here where nflows took
# 200 s of the suite's 15 minutes.
CONFIG = ExplorerConfig(num_states=1024, branching=4, horizon=200, resampling="systematic", fit_epochs=8,
                        temperature=0.5, max_log_weight_ratio=3.0,
                        density_hparams=(("hidden_features", 64), ("num_layers", 4), ("backend", "zuko")),
                        lr=1e-3, batch_size=2048, seed=0, min_ess_fraction=None)  # exact weights, as measured
CELL = 5.0


@pytest.fixture(scope="module")
def compact():
    return envs.make("maze", **COMPACT_LAYOUT)


def test_chronogem_fills_every_room(compact) -> None:
    res = Explorer(compact, CONFIG).run(progress=False)
    xy = np.asarray(res.states.obs)
    shares = compact.room_shares(xy)
    cover = free_space_coverage(xy, compact.free_cell_mask(CELL), (-100, 100, -100, 100), CELL)
    print("room shares", shares, "coverage", cover)
    assert shares["top_left"] > 0.15 and min(shares.values()) > 0.15, shares
    # measured with the zuko NSF under collision="stay" (the default): 1.0, 0.076 (seed 1: 0.99, 0.21);
    # with nflows' NSF: 0.99, 0.13, and under "stop": 1.0, 0.08
    assert cover["visited_fraction"] > 0.9 and cover["kl_to_uniform"] < 0.25, cover


def test_random_walk_with_as_many_interactions_stays_in_the_start_room(compact) -> None:
    walkers = CONFIG.num_states * CONFIG.branching  # N*K walkers of T steps: K*N*T interactions
    shares = random_walk_room_fractions(compact, jax.random.key(0), walkers, CONFIG.horizon)
    assert shares["start"] > 0.99 and shares["top_left"] == 0.0, shares


def test_coverage_metric_closed_forms(compact) -> None:
    free = compact.free_cell_mask(CELL)
    centres = -100 + CELL * (np.argwhere(free) + 0.5)
    even = free_space_coverage(centres, free, (-100, 100, -100, 100), CELL)
    assert even["visited_fraction"] == 1.0 and even["kl_to_uniform"] < 1e-12
    one = free_space_coverage(np.repeat(centres[:1], 10, 0), free, (-100, 100, -100, 100), CELL)
    assert one["kl_to_uniform"] == pytest.approx(np.log(free.sum()))
