"""Metrics against closed forms (entropy upper bound, the k-nearest-neighbour entropy, the degeneracy check,
grid and x coverage), the comparison plots, and the random-walk baseline on the maze."""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from conftest import assert_drawn

from chronogem import dataset, envs
from chronogem.baselines import RandomWalkConfig, num_walkers, random_walk_goals, save_random_walk
from chronogem.dataset import distinct_rows
from chronogem.envs.maze import COMPACT_LAYOUT
from chronogem.metrics import (
    EntropyConfig,
    coverage,
    entropy_upper_bound,
    knn_entropy,
    local_dimension,
    nearest_neighbours,
    split_distinct,
    x_histogram,
)

EXTENT = (-10.0, 10.0, -10.0, 10.0)  # a 10 x 10 grid of 2 x 2 cells
CELL = 2.0


# -- the entropy upper bound ------------------------------------------------------------------------------
def test_uniform_box_bound_approaches_log_volume_with_the_default_config() -> None:
    """Uniform on a box: H = log(volume). The default config's bound must come within 0.3 nats and not
    fall below it beyond 3 standard errors (it is an upper bound)."""
    g = torch.Generator().manual_seed(0)
    lo, width = torch.tensor([-1.0, 0.5]), torch.tensor([1.0, 3.0])
    states = lo + width * torch.rand(10000, 2, generator=g)
    log_volume = math.log(3.0)
    r = entropy_upper_bound(states)
    assert r["num_train"] == r["num_held_out"] == 5000
    assert log_volume - 3 * r["standard_error"] <= r["cross_entropy"] < log_volume + 0.3, r


def test_gaussian_bound_matches_the_closed_form_entropy() -> None:
    """N(mu, A A^T) in 3-D, fitted by the Gaussian model: H = 0.5 log det(2 pi e cov) within 0.05 nats."""
    g = torch.Generator().manual_seed(1)
    a = torch.tensor([[1.0, 0.0, 0.0], [0.8, 0.5, 0.0], [-0.3, 0.2, 2.0]])
    states = torch.randn(40000, 3, generator=g) @ a.T + torch.tensor([3.0, -1.0, 0.5])
    true_entropy = 0.5 * torch.logdet(2 * math.pi * math.e * (a @ a.T)).item()
    config = EntropyConfig(density="gaussian", hparams=())  # the closed-form fit
    r = entropy_upper_bound(states, config)
    assert abs(r["cross_entropy"] - true_entropy) < 0.05, (r, true_entropy)
    # the standard error of -log p under a d-dimensional Gaussian is sqrt(d / 2 / n)
    assert r["standard_error"] == pytest.approx(math.sqrt(1.5 / 20000), rel=0.1)


def test_constant_coordinates_are_left_out_of_the_bound() -> None:
    """A 2-D Gaussian with constant columns inserted (a planar body's y coordinates): the bound is the
    2-D Gaussian's closed-form entropy, over 2 dims; with the option off it is swamped by the spikes."""
    g = torch.Generator().manual_seed(3)
    a = torch.tensor([[1.0, 0.0], [0.6, 0.7]])
    xy = torch.randn(20000, 2, generator=g) @ a.T
    states = torch.stack([xy[:, 0], torch.full((20000,), 0.25), xy[:, 1], torch.zeros(20000)], 1)
    true_entropy = 0.5 * torch.logdet(2 * math.pi * math.e * (a @ a.T)).item()
    config = EntropyConfig(density="gaussian", hparams=())  # the closed-form fit
    r = entropy_upper_bound(states, config)
    assert (r["dims"], r["constant_axes"]) == (2, [1, 3])
    assert abs(r["cross_entropy"] - true_entropy) < 0.05, (r, true_entropy)
    kept = entropy_upper_bound(states, dataclasses.replace(config, drop_constant_axes=False))
    assert kept["dims"] == 4 and kept["constant_axes"] == [] and kept["cross_entropy"] < true_entropy - 5
    with pytest.raises(ValueError, match="every one of the 2 coordinates is constant"):
        entropy_upper_bound(torch.ones(100, 2), config)


def test_entropy_bound_is_reproducible_and_leaves_torch_rng_alone() -> None:
    states = torch.randn(400, 2, generator=torch.Generator().manual_seed(2))
    config = EntropyConfig(density="gaussian", hparams=(), epochs=2, batch_size=64, lr=1e-2, train_fraction=0.75)
    torch.manual_seed(123)
    before = torch.rand(3)
    torch.manual_seed(123)
    first = entropy_upper_bound(states, config)
    assert torch.equal(torch.rand(3), before)
    assert entropy_upper_bound(states.numpy(), config) == first
    assert (first["num_train"], first["num_held_out"]) == (300, 100)
    assert entropy_upper_bound(states, dataclasses.replace(config, seed=1)) != first


def test_entropy_bound_rejects_bad_inputs() -> None:
    ok = torch.randn(100, 2)
    with pytest.raises(ValueError, match=r"\(n, d\)"):
        entropy_upper_bound(torch.randn(100))
    with pytest.raises(ValueError, match="too few"):
        entropy_upper_bound(torch.randn(3, 2))
    bad = ok.clone()
    bad[5, 1] = float("nan")
    bad[7, 0] = float("inf")
    with pytest.raises(ValueError, match=r"NaN or inf \(2 of 100 rows\)"):
        entropy_upper_bound(bad)
    with pytest.raises(ValueError, match="train_fraction"):
        entropy_upper_bound(ok, EntropyConfig(train_fraction=1.0))
    with pytest.raises(ValueError, match="unknown density model"):
        entropy_upper_bound(ok, EntropyConfig(density="kde"))


def _with_copies(x: torch.Tensor, copies: int, seed: int) -> torch.Tensor:
    """``x`` (n, d) followed by ``copies`` rows drawn from it at random (what ChronoGEM's resampling leaves):
    its distinct rows, in their first-occurrence order, are ``x`` itself."""
    pick = torch.randint(x.shape[0], (copies,), generator=torch.Generator().manual_seed(seed))
    return torch.cat([x, x[pick]])


def test_copies_are_removed_before_the_split() -> None:
    """A set of 3,000 distinct states and 5,000 copies of them: the bound is that of the distinct rows (the
    same split, the same fit: equal to the last bit), num_distinct counts them, and no held-out row of the
    split has a copy in the train part."""
    g = torch.Generator().manual_seed(4)
    distinct = torch.randn(3000, 2, generator=g) @ torch.tensor([[1.0, 0.0], [0.5, 0.3]])
    states = _with_copies(distinct, 5000, seed=5)
    np.testing.assert_array_equal(distinct_rows(states).numpy(), np.arange(3000))
    config = EntropyConfig(density="gaussian", hparams=())
    r = entropy_upper_bound(states, config)
    assert {**r, "num_states": 3000} == entropy_upper_bound(distinct, config)
    assert (r["num_states"], r["num_distinct"], r["num_train"], r["num_held_out"]) == (8000, 3000, 1500, 1500)

    train, held_out = split_distinct(states[distinct_rows(states)], config.train_fraction, config.seed)
    matches = (held_out[:, None, :] == train[None, :, :]).all(-1)  # (held out, train)
    assert not matches.any()
    # Without the removal the same split of the rows would put copies on both sides.
    train_raw, held_raw = split_distinct(states, config.train_fraction, config.seed)
    assert (held_raw[:, None, :] == train_raw[None, :, :]).all(-1).any(1).float().mean() > 0.3


@pytest.mark.usefixtures("one_torch_thread")
def test_nearest_neighbours_match_brute_force() -> None:
    """Distances and indices equal those of a full float64 distance matrix, whatever the chunking, and
    keep their precision for neighbours 1e-9 apart at a norm of 1e3 (where ||a||^2 + ||b||^2 - 2 a.b alone
    has rounding errors of 1e-10 in the squared distance, about the squared distance itself)."""
    g = torch.Generator().manual_seed(6)
    points = torch.randn(300, 4, generator=g, dtype=torch.float64)
    points[1] = points[0] + 1e-9
    points += 1e3
    full = torch.cdist(points, points, compute_mode="donot_use_mm_for_euclid_dist")
    full.fill_diagonal_(math.inf)
    want_d, want_i = torch.topk(full, 5, dim=1, largest=False)
    queries = torch.arange(300)
    for chunk in (None, 7, 300):
        d, i = nearest_neighbours(points, queries, 5, chunk)
        torch.testing.assert_close(d, want_d, rtol=1e-9, atol=0.0)
        np.testing.assert_array_equal(i.numpy(), want_i.numpy())
    assert d[0, 0] == pytest.approx(float((points[1] - points[0]).norm()), rel=1e-9)
    with pytest.raises(ValueError, match="k < number of points"):
        nearest_neighbours(points[:5], torch.arange(5), 5)


def _box(n: int, d: int, seed: int) -> tuple[torch.Tensor, float]:
    lo, width = torch.linspace(-1.0, 0.5, d), torch.linspace(1.0, 3.0, d)
    return lo + width * torch.rand(n, d, generator=torch.Generator().manual_seed(seed)), float(torch.log(width).sum())


def _gaussian(n: int, d: int, seed: int) -> tuple[torch.Tensor, float]:
    a = torch.eye(d) + 0.3 * torch.tril(torch.ones(d, d), -1) + torch.diag(torch.linspace(0.0, 2.0, d))
    x = torch.randn(n, d, generator=torch.Generator().manual_seed(seed)) @ a.T + 5.0
    return x, 0.5 * torch.logdet(2 * math.pi * math.e * (a @ a.T)).item()


@pytest.mark.usefixtures("one_torch_thread")
@pytest.mark.parametrize("d, box_tol, gauss_tol", [(1, 0.05, 0.06), (2, 0.06, 0.08), (6, 0.75, 0.2)])
def test_knn_entropy_matches_closed_forms(d: int, box_tol: float, gauss_tol: float) -> None:
    """Kozachenko-Leonenko (k = 3) on 5,000 points, 3 seeds: uniform on a box, H = log volume; a correlated
    Gaussian, H = 0.5 log det(2 pi e Sigma). Measured errors (seeds 0-4, 2,000 and 5,000 points): in 1-D and
    2-D within 0.04 nats for both; in 6-D the Gaussian within 0.12, the box +0.5 to +0.63. The box's bias is
    the estimator's known boundary effect: a point near a face has part of its k-NN ball outside the
    support, so its radius and the estimate come out too large, and in 6-D most points are near a face.
    The tolerances are those measurements with a margin; the 6-D box must err upwards."""
    for seed in range(3):
        x, h = _box(5000, d, seed)
        r = knn_entropy(x)
        # float32 draws can repeat in 1-D (2 of 5,000 for seed 0): those are removed as copies
        assert (r.k, r.num_states, r.num_distinct, r.dims, r.constant_axes) == (3, 5000, len(torch.unique(x, dim=0)), d, ())
        assert abs(r.entropy - h) < box_tol, (seed, r.entropy, h)
        if d == 6:
            assert r.entropy > h + 0.3
        y, h = _gaussian(5000, d, seed)
        assert abs(knn_entropy(y).entropy - h) < gauss_tol, (seed, knn_entropy(y).entropy, h)


@pytest.mark.usefixtures("one_torch_thread")
def test_knn_entropy_ignores_copies_and_constant_coordinates() -> None:
    """Copies of rows and a constant column leave the estimate exactly as on the distinct rows of the
    varying columns; the chunk size changes nothing; too few distinct points for k is an error."""
    y, _ = _gaussian(2000, 2, seed=7)
    plain = knn_entropy(y)
    padded = torch.stack([y[:, 0], torch.full((2000,), 3.0), y[:, 1]], 1)
    r = knn_entropy(_with_copies(padded, 3000, seed=8), chunk_size=333)
    assert (r.num_states, r.num_distinct, r.dims, r.constant_axes) == (5000, 2000, 2, (1,))
    assert r.entropy == pytest.approx(plain.entropy, abs=1e-9)
    assert knn_entropy(y, k=5).entropy == pytest.approx(plain.entropy, abs=0.1)  # consistent for any k
    with pytest.raises(ValueError, match="too few for the k = 3"):
        knn_entropy(torch.tensor([[0.0, 1.0], [1.0, 0.0], [2.0, 2.0], [0.0, 1.0]]))


@pytest.mark.usefixtures("one_torch_thread")
def test_local_dimension_of_full_and_flat_sets() -> None:
    """Samples with a density (6-D box and Gaussian) are full-dimensional in every neighbourhood; a plane
    embedded linearly in 4-D (two coordinates functions of the other two) has local dimension 2."""
    for x in (_box(4000, 6, 0)[0], _gaussian(4000, 6, 0)[0]):
        r = local_dimension(x)
        assert (r.median, r.full_fraction, r.neighbours, r.dims) == (6, 1.0, 18, 6)
    uv = torch.rand(4000, 2, generator=torch.Generator().manual_seed(9))
    plane = torch.cat([uv, uv @ torch.tensor([[1.0, 2.0], [-0.5, 0.3]])], 1)
    r = local_dimension(plane)
    assert (r.median, r.full_fraction, r.dims) == (2, 0.0, 4)


@pytest.mark.usefixtures("one_torch_thread")
def test_a_curve_in_3d_is_flagged_and_its_parameter_is_not() -> None:
    """A helix (cos t, sin t, t / 2), t uniform on [0, 4 pi]: the 3-D points have no density (their entropy
    is minus infinity). The bound on them is flagged degenerate (local dimension 1), and the k-NN estimate
    shows why: treated as 3-D, a 1-D set's estimate falls by (3 - 1) log 2 each time the set doubles
    (d log r_k falls by 3 log 2, psi(n) rises by log 2), measured 1.39 for 2,000 -> 4,000 points. On the
    curve's own coordinate t, the bound is not flagged and matches H = log(4 pi) = 2.531 (measured 2.555 to
    2.584 over 3 seeds at this config); so does the k-NN estimate (within 0.01)."""
    g = torch.Generator().manual_seed(0)
    t = 4 * math.pi * torch.rand(4000, generator=g)
    helix = torch.stack([t.cos(), t.sin(), 0.5 * t], 1)
    true_entropy = math.log(4 * math.pi)
    config = EntropyConfig(epochs=20, batch_size=128)
    on_curve = entropy_upper_bound(helix, config)
    assert on_curve["degenerate"] and (on_curve["local_dims"], on_curve["dims"]) == (1, 3)
    small, large = knn_entropy(helix[:2000]).entropy, knn_entropy(helix).entropy
    assert large - small == pytest.approx(-2 * math.log(2), abs=0.15)
    intrinsic = entropy_upper_bound(t[:, None], config)
    assert not intrinsic["degenerate"] and (intrinsic["local_dims"], intrinsic["dims"]) == (1, 1)
    assert true_entropy - 3 * intrinsic["standard_error"] <= intrinsic["cross_entropy"] < true_entropy + 0.1, intrinsic
    assert knn_entropy(t[:, None]).entropy == pytest.approx(true_entropy, abs=0.03)


# -- grid coverage --------------------------------------------------------------------------------------
def _centres(cells: np.ndarray) -> np.ndarray:
    """Centres of grid cells given as (i, j) indices (k, 2) of the EXTENT / CELL grid."""
    return np.asarray([EXTENT[0], EXTENT[2]]) + CELL * (np.asarray(cells, np.float64) + 0.5)


def test_coverage_even_spread_over_k_cells() -> None:
    cells = np.array([[0, 0], [3, 7], [9, 9], [5, 1], [2, 2]])
    xy = np.repeat(_centres(cells), 4, axis=0)  # 4 points in each of k = 5 cells
    c = coverage(xy, EXTENT, CELL)
    assert (c["occupied"], c["num_cells"], c["num_inside"], c["num_outside"]) == (5, 100, 20, 0)
    assert c["occupied_fraction"] == 0.05
    assert c["entropy"] == pytest.approx(math.log(5))
    assert c["kl_to_uniform_occupied"] == pytest.approx(0.0, abs=1e-12)


def test_coverage_everything_in_one_cell() -> None:
    xy = _centres([[4, 6]]) + np.random.default_rng(0).uniform(-0.9, 0.9, (50, 2))
    c = coverage(xy, EXTENT, CELL)
    assert (c["occupied"], c["entropy"], c["kl_to_uniform_occupied"]) == (1, 0.0, 0.0)


def test_coverage_three_to_one_split_has_the_exact_kl() -> None:
    xy = np.concatenate([np.repeat(_centres([[1, 1]]), 3, 0), _centres([[8, 2]])])
    c = coverage(xy, EXTENT, CELL)
    kl = math.log(2) + 0.75 * math.log(0.75) + 0.25 * math.log(0.25)  # log 2 - H(3/4, 1/4)
    assert c["occupied"] == 2 and c["kl_to_uniform_occupied"] == pytest.approx(kl, rel=1e-12)


def test_coverage_points_outside_the_extent_are_counted_apart() -> None:
    """Outside points are left out of every statistic and counted in num_outside; the extent's upper edge
    belongs to the last cell (numpy.histogram2d's convention)."""
    inside = np.repeat(_centres([[0, 0], [9, 9]]), 2, 0)
    outside = np.array([[-10.5, 0.0], [0.0, 10.01], [1e6, -1e6]])
    edge = np.array([[10.0, 10.0]])  # upper corner: cell (9, 9)
    c = coverage(np.concatenate([inside, outside, edge]), EXTENT, CELL)
    assert (c["num_inside"], c["num_outside"], c["occupied"]) == (5, 3, 2)
    assert c["kl_to_uniform_occupied"] == pytest.approx(math.log(2) + 0.6 * math.log(0.6) + 0.4 * math.log(0.4))
    none = coverage(outside, EXTENT, CELL)
    assert none["occupied"] == 0 and none["num_outside"] == 3 and math.isnan(none["kl_to_uniform_occupied"])


def test_coverage_rejects_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        coverage(np.zeros((4, 3)), EXTENT, CELL)
    with pytest.raises(ValueError, match="NaN or inf"):
        coverage(np.array([[0.0, np.nan]]), EXTENT, CELL)
    with pytest.raises(ValueError, match="whole number of cells"):
        coverage(np.zeros((4, 2)), EXTENT, 3.0)


def test_x_histogram_closed_forms() -> None:
    x = np.concatenate([np.full(3, 0.5), np.full(1, 2.5), [-1.0, 4.0]])  # 3:1 over bins 0 and 2, two outside
    h = x_histogram(x, bins=4, range=(0.0, 4.0))  # 4.0 is the upper edge: the last bin
    np.testing.assert_array_equal(h["counts"], [3, 0, 1, 1])
    np.testing.assert_allclose(h["edges"], [0, 1, 2, 3, 4])
    assert (h["occupied"], h["num_cells"], h["num_inside"], h["num_outside"]) == (3, 4, 5, 1)
    p = np.array([0.6, 0.2, 0.2])
    assert h["entropy"] == pytest.approx(-np.sum(p * np.log(p)))
    assert h["kl_to_uniform_occupied"] == pytest.approx(math.log(3) - h["entropy"])
    even = x_histogram(np.arange(10) + 0.5, bins=10, range=(0.0, 10.0))
    assert even["occupied_fraction"] == 1.0 and even["kl_to_uniform_occupied"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match=r"\(n,\)"):
        x_histogram(np.zeros((3, 2)), 4, (0.0, 1.0))


# -- plots ------------------------------------------------------------------------------------------------
def test_comparison_plots_write_pngs(tmp_path) -> None:
    from chronogem import plots

    rng = np.random.default_rng(0)
    maze = envs.make("maze")
    paths = [os.path.join(tmp_path, f) for f in ("box.png", "maze.png", "sky.png", "x.png")]
    plots.entropy_boxplot(paths[0], {"chronogem": [8.1, 8.3, 8.2], "random walk": [5.0]}, "maze")
    plots.heatmap_grid(paths[1], [("a", rng.uniform(10, 100, (500, 2))), ("b", rng.normal(50, 3, (500, 2)))],
                       (-100, 100, -100, 100), 5.0, walls=maze.walls)
    plots.heatmap_grid(paths[2], [("ant", rng.normal(0, 2, (300, 2)))], (-8, 8, -8, 8), 0.5)
    plots.x_histograms(paths[3], {"chronogem": rng.normal(0, 3, 400), "random walk": rng.normal(0, 1, 400)}, 30)
    for p in paths:
        assert_drawn(p)
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(p) for p in paths)  # no temporary left


# -- the random-walk baseline -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class _StepCounting:
    """The maze with a per-state step counter in its physics: counts exactly how many steps each walker
    took."""

    maze: envs.Env

    def __getattr__(self, name: str):
        return getattr(self.maze, name)

    def reset(self, key: jax.Array, num: int) -> envs.State:
        s = self.maze.reset(key, num)
        return envs.State(physics={**s.physics, "steps": jnp.zeros(num, jnp.int32)}, obs=s.obs)

    def step(self, state: envs.State, action: jax.Array) -> envs.State:
        s = self.maze.step(envs.State(physics={"pos": state.physics["pos"]}, obs=state.obs), action)
        return envs.State(physics={**s.physics, "steps": state.physics["steps"] + 1}, obs=s.obs)


@pytest.fixture(scope="module")
def maze() -> envs.Env:
    return envs.make("maze")


def test_random_walk_takes_exactly_n_times_t_steps(maze) -> None:
    counting = _StepCounting(maze)
    state, info = random_walk_goals(counting, RandomWalkConfig(num_states=37, horizon=25, chunk_size=10))
    assert state.obs.shape == (37, 2) and state.num == 37
    np.testing.assert_array_equal(np.asarray(state.physics["steps"]), 25)  # padding walkers dropped
    assert info["interactions"] == 37 * 25 == int(np.sum(state.physics["steps"]))
    assert (info["num_states"], info["horizon"]) == (37, 25)


def test_random_walk_ends_in_free_space_and_moves() -> None:
    compact = envs.make("maze", **COMPACT_LAYOUT)  # 30 x 30 rooms: many walkers meet walls in 300 steps
    state, _ = random_walk_goals(compact, RandomWalkConfig(num_states=512, horizon=300, seed=3))
    xy = np.asarray(compact.root_xy(state))
    assert np.isfinite(xy).all() and not np.asarray(compact.in_wall(xy)).any()
    # a uniform step in [-1, 1]^2 has E|d|^2 = 2/3, so walkers spread ~sqrt(200) from the start until walls
    spread = np.sqrt(np.mean(np.sum((xy - np.asarray(COMPACT_LAYOUT["start"])) ** 2, -1)))
    assert 5.0 < spread < math.sqrt(300 * 2 / 3) + 1.0, spread


def test_random_walk_budget_rule(maze) -> None:
    config = RandomWalkConfig(num_states=99, horizon=64)
    assert num_walkers(config) == 99
    assert num_walkers(config, interactions=1000) == 15  # 1000 // 64
    state, info = random_walk_goals(maze, config, interactions=1000)
    assert state.num == 15 and info["interactions"] == 960
    assert num_walkers(config, interactions=64) == 1
    with pytest.raises(ValueError, match="less than one episode"):
        random_walk_goals(maze, config, interactions=63)
    with pytest.raises(ValueError, match="num_states"):
        random_walk_goals(maze, dataclasses.replace(config, num_states=0))


def test_random_walk_is_deterministic_for_a_seed_and_independent_of_chunks(maze) -> None:
    config = RandomWalkConfig(num_states=50, horizon=40, chunk_size=50, seed=7)
    a = np.asarray(random_walk_goals(maze, config)[0].obs)
    b = np.asarray(random_walk_goals(maze, config)[0].obs)
    chunked = np.asarray(random_walk_goals(maze, dataclasses.replace(config, chunk_size=7))[0].obs)
    other = np.asarray(random_walk_goals(maze, dataclasses.replace(config, seed=8))[0].obs)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, chunked)
    assert np.abs(a - other).max() > 1.0
    assert len(np.unique(a, axis=0)) == 50  # every walker draws its own actions
    walked = np.asarray(jax.jit(lambda k: envs.random_walk(maze, k, 50, 40))(jax.random.key(7)))
    np.testing.assert_array_equal(walked[-1], a)  # the env's random walk, kept step by step, is the same walk


def test_random_walk_goal_set_round_trip(maze, tmp_path) -> None:
    config = RandomWalkConfig(num_states=4, horizon=16, seed=2)
    state, info = random_walk_goals(maze, config, interactions=160)
    path = os.path.join(tmp_path, "rw.npz")
    save_random_walk(path, "maze", state, config, extra={"wall_s": info["wall_s"]})
    goals = dataset.load_goals(path, env="maze", with_ancestry=True)
    assert len(goals) == 10 and goals.ancestry is None
    assert goals.meta["method"] == "random_walk" and goals.meta["interactions"] == 160
    assert goals.meta["config"]["num_states"] == 10 and goals.meta["seed"] == 2
    np.testing.assert_array_equal(goals.obs.numpy(), np.asarray(state.obs))
    np.testing.assert_array_equal(goals.physics["pos"].numpy(), np.asarray(state.physics["pos"]))
