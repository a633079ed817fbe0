"""ChronoGEM: the resampling theorem, the explorer's bookkeeping, priors, diverged physics, ancestry."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from scipy import stats

from chronogem import density, envs
from chronogem.envs.core import State
from chronogem.explorer import (Explorer, ExplorerConfig, fit_updates_per_step, log_weights, replay, torso_above, weight_exponent)
from chronogem.explorer.weights import ess, resample, tempered_exponent

TINY = dict(density_hparams=(("hidden_features", 16), ("num_layers", 2)), lr=1e-3, batch_size=256)


def _triangular_samples(n: int, g: torch.Generator) -> torch.Tensor:
    """Samples of f(x, y) = 4xy on [0, 1]^2 (each coordinate has density 2x: sqrt of a uniform)."""
    return torch.sqrt(torch.rand(n, 2, generator=g))


def _chi_square_uniform(x: torch.Tensor, bins: int = 10) -> tuple[float, float]:
    h, _, _ = np.histogram2d(x[:, 0].numpy(), x[:, 1].numpy(), bins=bins, range=[[0, 1], [0, 1]])
    return stats.chisquare(h.ravel())


@pytest.mark.parametrize("method", ["multinomial", "systematic"])
def test_exact_inverse_density_resampling_is_uniform(method: str) -> None:
    """The appendix's theorem: resampling f-distributed points with weights 1/f gives uniform points."""
    g = torch.Generator().manual_seed(0)
    x = _triangular_samples(400_000, g)
    log_f = torch.log(4 * x[:, 0] * x[:, 1])
    cfg = ExplorerConfig(min_ess_fraction=None)  # the theorem is about the exact weights
    idx = resample(log_weights(log_f, torch.ones(len(x), dtype=torch.bool), cfg), 20_000, method, g)
    chi2, p = _chi_square_uniform(x[idx])
    assert p > 1e-3, f"chi2={chi2:.1f}, p={p:.2e}"
    # and without reweighting the same test rejects uniformity outright
    assert _chi_square_uniform(x[:20_000])[1] < 1e-10


def test_fitted_density_resampling_is_close_to_uniform() -> None:
    g = torch.Generator().manual_seed(1)
    torch.manual_seed(1)
    x = _triangular_samples(100_000, g)
    model = density.make("nsf", 2, hidden_features=32, num_layers=3, tail_bound=3.0)
    opt = None
    for _ in range(8):
        opt = density.fit(model, x, batch_size=2048, lr=5e-3, optimizer=opt, generator=g).optimizer
    with torch.no_grad():
        log_f = density.log_prob_batched(model, x)
    idx = resample(-log_f, 20_000, "systematic", g)
    chi2, _ = _chi_square_uniform(x[idx])
    raw, _ = _chi_square_uniform(x[:20_000])
    print(f"chi-square over 100 cells: fitted NSF {chi2:.0f}, no reweighting {raw:.0f} (dof 99)")
    assert chi2 < 6 * 99 and chi2 < raw / 20  # measured: 438 against 15587


def test_systematic_resampling_counts_are_within_one_of_expected() -> None:
    g = torch.Generator().manual_seed(2)
    logw = torch.randn(50, generator=g)
    idx = resample(logw, 1000, "systematic", g)
    counts = torch.bincount(idx, minlength=50).float()
    expected = torch.softmax(logw, 0) * 1000
    assert (counts - expected).abs().max() <= 1.0 + 1e-4


def test_ess_closed_forms() -> None:
    assert float(ess(torch.zeros(10))) == pytest.approx(10.0)
    assert float(ess(torch.tensor([0.0, -torch.inf, -torch.inf]))) == pytest.approx(1.0)
    # two weights 3:1 -> (4)^2 / (9 + 1) = 1.6
    assert float(ess(torch.log(torch.tensor([3.0, 1.0])))) == pytest.approx(1.6)


@pytest.mark.parametrize("spread", [0.1, 5.0, 200.0])
def test_tempered_exponent_is_the_largest_keeping_the_ess(spread: float) -> None:
    """Adaptive tempering: the exponent is the full temperature when the weights are tame, and otherwise
    the largest one whose ESS still meets the target (the ESS falls as the exponent grows)."""
    g = torch.Generator().manual_seed(3)
    log_prob = spread * torch.randn(5000, generator=g, dtype=torch.float64)
    allowed = torch.rand(5000, generator=g) > 0.1
    score = torch.where(allowed, -log_prob, torch.full_like(log_prob, -torch.inf))
    beta = float(tempered_exponent(score, allowed, 1.0, 0.5))
    target = 0.5 * float(allowed.sum())
    assert 0.0 <= beta <= 1.0
    assert float(ess(beta * score)) >= target * (1 - 1e-6)
    if beta < 1.0:  # maximal: a little more exponent breaks the target
        assert float(ess((beta + 1e-6 + 1e-3 * beta) * score)) < target
    if spread == 0.1:
        assert beta == 1.0
    if spread == 200.0:
        assert beta < 0.02
        # the paper's fixed exponent would leave a handful of effective samples
        assert float(ess(score)) < 5
    cfg = ExplorerConfig(min_ess_fraction=0.5)
    assert float(weight_exponent(log_prob, allowed, cfg)) == pytest.approx(beta)
    assert float(weight_exponent(log_prob, allowed, dataclasses.replace(cfg, min_ess_fraction=None))) == 1.0


def test_the_bodies_default_resampling_takes_about_one_child_per_parent_under_flat_weights() -> None:
    """The bodies' default resampling is systematic: with flat weights over N parents' K adjacent children,
    the N picks take exactly one child of every parent, where the paper's N independent draws leave about
    N / e parents without a child and others with several."""
    cfg = ExplorerConfig()
    assert cfg.resampling == "systematic"
    n, k = 1024, 4
    flat = torch.zeros(n * k)
    g = torch.Generator().manual_seed(0)
    parents = resample(flat, n, cfg.resampling, g) // k
    assert torch.equal(torch.bincount(parents, minlength=n), torch.ones(n, dtype=torch.long))
    drawn = torch.bincount(resample(flat, n, "multinomial", g) // k, minlength=n)
    assert 0.3 < float((drawn == 0).float().mean()) < 0.45 and int(drawn.max()) >= 3


def test_the_bodies_default_tempers_to_an_ess_of_three_quarters_of_the_candidates() -> None:
    """The bodies' default (ExplorerConfig's own): weights density^-beta with the largest beta that keeps
    their ESS at 3/4 of the allowed candidates. Log-densities spread by 3 nats (the flows' spread measured
    in docs/bodies.md) give a beta well below the paper's 1, whose own ESS would be far below the target."""
    from chronogem.explorer import env_config

    cfg = ExplorerConfig()
    assert cfg.min_ess_fraction == 0.75 and env_config("hopper").min_ess_fraction == 0.75
    assert env_config("maze").min_ess_fraction is None  # the maze keeps its capped exact weights
    g = torch.Generator().manual_seed(5)
    log_prob = 3.0 * torch.randn(4096, generator=g)
    allowed = torch.rand(4096, generator=g) > 0.05
    beta = float(weight_exponent(log_prob, allowed, cfg))
    score = torch.where(allowed, -log_prob, torch.full_like(log_prob, -torch.inf))
    assert 0.0 < beta < 0.5
    assert float(ess(beta * score)) >= 0.75 * float(allowed.sum()) * (1 - 1e-5)
    assert float(ess(score)) < 0.05 * float(allowed.sum())
    half = float(weight_exponent(log_prob, allowed, dataclasses.replace(cfg, min_ess_fraction=0.5)))
    assert half > beta  # a lower target lets rarer states weigh more


def test_weight_bounds_and_exclusions() -> None:
    lp = torch.tensor([0.0, -1.0, -20.0, -3.0])
    allowed = torch.tensor([True, True, True, False])
    lw = log_weights(lp, allowed, ExplorerConfig(max_log_weight_ratio=2.0, min_ess_fraction=None))
    assert lw[3] == -np.inf
    assert lw[2] <= torch.median(torch.tensor([0.0, 1.0, 20.0])) + 2.0 + 1e-6
    idx = resample(lw, 500, "multinomial", torch.Generator().manual_seed(0))
    assert not (idx == 3).any()


@pytest.fixture(scope="module")
def maze_run():
    env = envs.make("maze")
    cfg = ExplorerConfig(num_states=64, branching=3, horizon=12, seed=3, **TINY)
    ex = Explorer(env, cfg)
    return env, cfg, ex, ex.run(progress=False)


def test_interactions_shapes_and_no_recompilation(maze_run) -> None:
    env, cfg, ex, res = maze_run
    assert res.interactions == cfg.branching * cfg.num_states * cfg.horizon
    assert res.states.obs.shape == (cfg.num_states, 2)
    assert len(res.stats) == cfg.horizon and len(res.ancestry.parents) == cfg.horizon
    assert ex._branch._cache_size() == 1 and ex._take._cache_size() == 1
    assert all(np.isfinite(s.mean_log_prob) and 0 < s.ess <= cfg.num_states * cfg.branching for s in res.stats)


def test_ancestry_replays_to_the_final_state(maze_run) -> None:
    env, cfg, _, res = maze_run
    for i in (0, 17, cfg.num_states - 1):
        lineage = res.ancestry.lineage(i)
        assert len(lineage) == cfg.horizon + 1 and lineage[-1] == i
        np.testing.assert_allclose(np.asarray(replay(env, res, i).obs[0]), np.asarray(res.states.obs[i]), atol=1e-5)


def test_ancestry_replays_on_a_body() -> None:
    from conftest import compiled_env

    env = compiled_env("hopper").env
    cfg = ExplorerConfig(num_states=8, branching=2, horizon=4, seed=0, **TINY)
    res = Explorer(env, cfg).run(progress=False)
    for i in (0, 5):
        got = np.asarray(replay(env, res, i).obs[0])
        np.testing.assert_allclose(got, np.asarray(res.states.obs[i]), atol=1e-4)


class _Diverging:
    """The maze, except that any move ending right of x = 52 blows up to NaN (a stand-in for diverged
    physics); states left of x = 48 are flagged by the test prior."""

    def __init__(self):
        self.inner = envs.make("maze")
        for name in ("name", "obs_dim", "action_dim", "action_low", "action_high", "body_names", "engine",
                     "splits_batch"):
            setattr(self, name, getattr(self.inner, name))

    def reset(self, key, num):
        return self.inner.reset(key, num)

    def step(self, state, action):
        s = self.inner.step(state, action)
        bad = s.obs[:, :1] > 50.5
        pos = jnp.where(bad, jnp.nan, s.physics["pos"])
        return State(physics={"pos": pos}, obs=pos)

    def observe(self, state):
        return state.obs

    def root_xy(self, state):
        return state.obs

    def torso_height(self, state):
        return state.obs[:, 0] - 49.5  # "torso above 0" <=> x > 49.5


def test_diverged_candidates_get_zero_weight_and_are_counted() -> None:
    env = _Diverging()
    cfg = ExplorerConfig(num_states=128, branching=4, horizon=6, seed=1, **TINY)
    res = Explorer(env, cfg).run(progress=False)
    assert sum(s.invalid for s in res.stats) > 0
    obs = np.asarray(res.states.obs)
    assert np.isfinite(obs).all() and (obs[:, 0] <= 50.5).all()


def test_prior_keeps_only_allowed_states_and_all_excluded_is_an_error() -> None:
    env = _Diverging()
    cfg = ExplorerConfig(num_states=128, branching=4, horizon=5, seed=2, **TINY)
    res = Explorer(env, cfg, prior=torso_above(0.0)).run(progress=False)
    assert sum(s.rejected for s in res.stats) > 0
    assert (np.asarray(res.states.obs)[:, 0] > 49.5).all()
    with pytest.raises(RuntimeError, match="every one of the 512 candidates was excluded"):
        Explorer(env, cfg, prior=torso_above(100.0)).run(progress=False)


def test_bad_config_is_a_clear_error() -> None:
    env = envs.make("maze")
    with pytest.raises(ValueError, match="resampling"):
        Explorer(env, ExplorerConfig(resampling="stratified", **TINY))
    with pytest.raises(ValueError, match=">= 1"):
        Explorer(env, ExplorerConfig(num_states=0, **TINY))
    with pytest.raises(ValueError, match="unknown density model"):
        Explorer(env, ExplorerConfig(density="kde"))


def test_few_density_updates_a_step_are_warned_about() -> None:
    """The paper's density settings give 256 updates a step at its N = 2^17 and 4 at N = 2^11, where the
    flow stays barely trained: the explorer says so when it is built, and not for the maze's main job."""
    assert fit_updates_per_step(ExplorerConfig()) == 2**19 // 2**11
    assert fit_updates_per_step(ExplorerConfig(num_states=2**11)) == 4
    assert fit_updates_per_step(ExplorerConfig(num_states=100, branching=3, batch_size=256, fit_epochs=2)) == 2
    env = envs.make("maze")
    small = dict(density_hparams=(("hidden_features", 16), ("num_layers", 2)))
    with pytest.warns(UserWarning, match="4 minibatch update"):
        Explorer(env, ExplorerConfig(num_states=2**11, **small))
    import warnings

    from chronogem.explorer import env_defaults

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Explorer(env, ExplorerConfig(**env_defaults("maze")))  # its grid density: fitted exactly, no minibatches
        Explorer(env, ExplorerConfig(num_states=2**11, density="gaussian", density_hparams=()))  # any exact solver
        Explorer(env, ExplorerConfig(num_states=2**11, batch_size=256, lr=1e-3, **small))  # the GPU comparison's
    with pytest.raises(ValueError, match="ExplorerConfig.batch_size = 0: must be an integer >= 1"):
        Explorer(env, ExplorerConfig(batch_size=0, **small))


def test_default_density_is_zukos_nsf_at_paper_size_and_runs() -> None:
    cfg = ExplorerConfig()
    model = density.make(cfg.density, 39, **dict(cfg.density_hparams))
    assert model.config.backend == "zuko" and model.config.num_layers == 8 and model.config.hidden_features == 512
    # zuko's NSF: per layer an MLP 39 -> 512 -> 512 -> 39 * (3 * 8 - 1) spline parameters (bins: 8 widths,
    # 8 heights, 7 inner derivatives), weights and biases
    per_layer = (39 * 512 + 512) + (512 * 512 + 512) + (512 * 39 * 23 + 39 * 23)
    assert model.num_parameters() == 8 * per_layer == 5_946_376
    small = ExplorerConfig(num_states=32, branching=2, horizon=3, lr=1e-3, batch_size=32,
                           density_hparams=(("hidden_features", 16), ("num_layers", 2), ("backend", "zuko")))
    res = Explorer(envs.make("maze"), small).run(progress=False)
    assert res.interactions == 32 * 2 * 3 and np.isfinite(res.stats[-1].mean_log_prob)


def test_compile_density_is_gpu_only_unless_asked(monkeypatch) -> None:
    """None compiles on a GPU only; True on a CPU too where a C++ compiler exists (inductor needs one; else a
    warning and eager); False never; nflows' NSF on the CPU only. On the command line: --compile-density,
    --no-compile-density, or neither (None)."""
    import argparse

    from chronogem.explorer import config as explorer_config
    from chronogem.options import add_config_options

    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    zuko_model = density.make("nsf", 2, hidden_features=8, num_layers=1, backend="zuko")
    nflows_model = density.make("nsf", 2, hidden_features=8, num_layers=1, backend="nflows")
    monkeypatch.setattr(explorer_config.shutil, "which", lambda name: "/usr/bin/" + name)
    decide = {flag: [explorer_config.compiles_density(ExplorerConfig(compile_density=flag), d, m)
                     for d in (cpu, gpu) for m in (zuko_model, nflows_model)] for flag in (None, True, False)}
    assert decide == {None: [False, False, True, False], True: [True, True, True, False],
                      False: [False, False, False, False]}
    monkeypatch.setattr(explorer_config.shutil, "which", lambda name: None)
    with pytest.warns(UserWarning, match="no C\\+\\+ compiler"):
        assert not explorer_config.compiles_density(ExplorerConfig(compile_density=True), cpu, zuko_model)
    with pytest.raises(ValueError, match="compile_density"):
        ExplorerConfig(compile_density="yes")
    parser = argparse.ArgumentParser()
    add_config_options(parser, ExplorerConfig, {})
    assert [vars(parser.parse_args(a))["compile_density"] for a in ([], ["--compile-density"], ["--no-compile-density"])] == [None, True, False]


def test_density_on_coordinates_fits_and_scores_the_joint_coordinates(monkeypatch) -> None:
    """density_on="coordinates": the density has the env's coordinate dimension (hopper: its 6 generalised
    positions, where its observation has 11 columns) and is fitted on Env.coordinates of the very
    candidates that the step branches; the survivors are still full states with their observations."""
    from conftest import compiled_env

    env = compiled_env("hopper").env
    cfg = ExplorerConfig(num_states=8, branching=2, horizon=1, seed=3, density_on="coordinates", **TINY)
    explorer = Explorer(env, cfg)
    assert explorer.model.dim == len(env.coordinate_names) == 6 != env.obs_dim
    seen = []
    real_fit = density.fit
    monkeypatch.setattr(density, "fit", lambda model, data, **kw: (seen.append(data.clone()), real_fit(model, data, **kw))[1])
    state = jax.device_put(explorer._reset(jax.random.key(0)), jax.devices()[0])
    key = jax.random.key(1)
    candidates = explorer._branch(state, key)[0]
    survivors, parents, _, stats = explorer.step(state, key, 1)
    np.testing.assert_allclose(seen[0].numpy(), np.asarray(env.coordinates(candidates.physics)), rtol=1e-6)
    assert survivors.obs.shape == (8, env.obs_dim) and np.isfinite(stats.mean_log_prob)
    with pytest.raises(ValueError, match="density_on"):
        ExplorerConfig(density_on="qpos")


def test_step_summary_closed_form() -> None:
    """One step's packed summary: mean and standard deviation of the valid candidates' log-densities (the
    spread the step record logs), the ESS and largest weight of the normalised weights, and the counts."""
    from chronogem.explorer import WeightSummary

    log_prob = torch.tensor([-1.0, -3.0, 0.0, 100.0])
    valid = torch.tensor([True, True, True, False])
    allowed = torch.tensor([True, False, True, False])
    logw = torch.log(torch.tensor([1.0, 1.0, 2.0, 1e-30]))
    got = WeightSummary(*WeightSummary.pack(log_prob, valid, allowed, logw, torch.tensor(0.5)).tolist())
    w = np.array([1.0, 1.0, 2.0, 1e-30]) / 4.0
    assert got.mean_log_prob == pytest.approx(-4.0 / 3)
    assert got.log_prob_std == pytest.approx(np.std([-1.0, -3.0, 0.0]), rel=1e-6)
    assert got.ess == pytest.approx(1.0 / (w**2).sum(), rel=1e-5) and got.max_weight == pytest.approx(0.5)
    assert (got.invalid, got.rejected, got.allowed, got.exponent) == (1, 1, 2, 0.5)


def test_a_compiled_nflows_density_fits_as_the_eager_one() -> None:
    """nflows' NSF compiled on the CPU (inductor; skipped without a C++ compiler): the compiled explorer's
    first step on the maze, fitted and scored before any resampling, matches the eager one's."""
    import shutil as sh

    from chronogem import explorer

    if not (sh.which("c++") or sh.which("g++") or sh.which("clang++")):
        pytest.skip("no C++ compiler for torch.compile on the CPU")
    env = envs.make("maze")
    tiny = dict(num_states=64, branching=2, horizon=1, batch_size=64, fit_epochs=2, lr=1e-3, density="nsf",
                density_hparams=(("hidden_features", 8), ("num_layers", 1), ("backend", "nflows")))
    firsts = []
    for compile_density in (True, False):
        ex = Explorer(env, ExplorerConfig(**tiny, compile_density=compile_density))
        assert explorer.compiles_density(ex.config, ex.device, ex.model) is compile_density
        firsts.append(ex.run(progress=False).stats[0])
    assert firsts[0].mean_log_prob == pytest.approx(firsts[1].mean_log_prob, abs=1e-4)
    assert firsts[0].ess == pytest.approx(firsts[1].ess, rel=1e-3)
