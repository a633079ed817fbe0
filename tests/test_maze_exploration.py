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

# The maze's own density and weight rule (its env defaults: the smoothed histogram, systematic resampling,
# bounded log-weights), at a CPU-test size on the compact layout.
CONFIG = ExplorerConfig(num_states=1024, branching=4, horizon=200, resampling="systematic", max_log_weight_ratio=3.0,
                        density="grid", density_hparams=(("cells", 128), ("bandwidth", 1.0)), seed=0,
                        min_ess_fraction=None, compile_density=False)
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
    # the compact layout's rooms are alike: a third each (measured 0.323 / 0.331 / 0.329)
    assert max(abs(v - 1 / 3) for v in shares.values()) < 0.05, shares
    # the zuko NSF at 8 epochs a step, tempered, gives 1.0 and 0.076 here
    assert cover["visited_fraction"] > 0.95 and cover["kl_to_uniform"] < 0.1, cover  # measured 1.0 and 0.025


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
