"""Density models: one contract over the registry, and closed-form checks."""

from __future__ import annotations

import math
import os

import pytest
import torch

from chronogem import density
from chronogem.density.gaussian import _cholesky_factor

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py: tiny models on a shared CPU

# Small configurations so the contract runs in seconds on a CPU.
SMALL = {
    "gaussian": {},
    "mixture": {"num_mixtures": 4},
    "rnade": {"num_mixtures": 3, "hidden_features": 16},
    "made": {"num_mixtures": 3, "hidden_features": 16},
    "realnvp": {"num_layers": 2, "hidden_features": 16},
    "maf": {"num_layers": 2, "hidden_features": 16},
    "nsf": {"num_layers": 2, "hidden_features": 16},
    "grid": {"cells": 32},
}
DIM = 3


def _data(n: int = 512, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, DIM, generator=g) * torch.tensor([1.0, 10.0, 0.1]) + torch.tensor([0.0, 50.0, -3.0])


def test_registry_is_complete_and_small_configs_cover_it() -> None:
    assert set(density.NAMES) == {"gaussian", "mixture", "rnade", "made", "realnvp", "maf", "nsf", "grid"}
    assert set(SMALL) == set(density.NAMES)


# Variants beside the registry's defaults: zuko's NSF, and the Gaussian and the mixture on the Adam path
# (their default is their own exact solver).
VARIANTS = {"nsf-zuko": ("nsf", {"backend": "zuko"}), "gaussian-adam": ("gaussian", {"solver": "adam"}),
            "mixture-adam": ("mixture", {"solver": "adam"})}


@pytest.fixture(params=list(SMALL) + list(VARIANTS))
def model(request: pytest.FixtureRequest) -> density.DensityModel:
    torch.manual_seed(0)
    name, extra = VARIANTS.get(request.param, (request.param, {}))
    return density.make(name, DIM, **SMALL[name], **extra)


def test_contract(model: density.DensityModel, tmp_path) -> None:
    x = _data()
    result = density.fit(model, x, epochs=2, batch_size=128, lr=1e-3)
    assert torch.isfinite(result.losses).all()
    if model.fits_exactly:  # the model's own solver: one loss per solver step, none worse than the last
        assert result.losses.ndim == 1 and (torch.diff(result.losses) <= 1e-4).all(), result.losses
    else:
        assert result.losses.shape == (2 * (512 // 128),)
    # standardisation comes from the data and lives with the model
    torch.testing.assert_close(model.loc, x.mean(0))
    lp = model.log_prob(x[:7])
    assert lp.shape == (7,) and torch.isfinite(lp).all()

    model.train()
    model.zero_grad()
    if any(True for _ in model.parameters()):  # the grid has none: its fit is its counts
        (-model.log_prob(x[:64]).mean()).backward()
    model.eval()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"{model.name}: no gradient reaches {name}"

    s = model.sample(11)
    assert s.shape == (11, DIM) and torch.isfinite(s).all()

    far = model.log_prob(torch.tensor([[1e4, -1e4, 1e4], [0.0, 1e5, 0.0]]))
    assert torch.isfinite(far).all() and (far < lp.min()).all()

    path = os.path.join(tmp_path, "m.pt")
    density.save(model, path)
    back = density.load(path)
    assert type(back) is type(model) and back.config == model.config
    torch.testing.assert_close(back.log_prob(x[:7]), model.log_prob(x[:7]))
    with pytest.raises(ValueError, match=r"shape \(batch, 3\)"):
        model.log_prob(torch.zeros(4, DIM + 1))


def test_unknown_names_and_corrupt_files(tmp_path) -> None:
    with pytest.raises(ValueError, match="unknown density model 'kde'.*gaussian.*nsf"):
        density.make("kde", 2)
    with pytest.raises(TypeError, match="unknown hyperparameter.*'layers'.*num_layers"):
        density.make("nsf", 2, layers=3)
    with pytest.raises(ValueError, match="backend"):
        density.make("nsf", 2, backend="jax")
    bad = os.path.join(tmp_path, "bad.pt")
    with open(bad, "wb") as f:
        f.write(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt or unreadable density model"):
        density.load(bad)
    foreign = os.path.join(tmp_path, "foreign.pt")
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(ValueError, match="not a density model file"):
        density.load(foreign)
    with pytest.raises(ValueError, match="NaN"):
        density.fit(density.make("gaussian", 2), torch.tensor([[0.0, float("nan")], [1.0, 2.0]]))


def test_a_constant_coordinate_is_learned_as_a_narrow_density_not_a_nan() -> None:
    """A coordinate that never moves (hopper's y) has zero variance: the fit stays finite, and the model puts
    its mass on the constant, so moving that coordinate off it lowers every point's log-density."""
    x = _data()
    x[:, 1] = 7.0
    m = density.make("nsf", DIM, **SMALL["nsf"])
    density.fit(m, x, epochs=3, batch_size=128)
    on = m.log_prob(x)
    off = x.clone()
    off[:, 1] = 7.5
    assert torch.isfinite(on).all()
    assert (m.log_prob(off) < on).all()


def test_gaussian_cross_entropy_matches_the_true_entropy() -> None:
    g = torch.Generator().manual_seed(1)
    a = torch.tensor([[1.0, 0.0, 0.0], [0.8, 0.5, 0.0], [-0.3, 0.2, 2.0]])
    cov = a @ a.T
    sample = lambda n: torch.randn(n, 3, generator=g) @ a.T + torch.tensor([3.0, -1.0, 0.5])  # noqa: E731
    train, test = sample(20000), sample(20000)
    true_entropy = 0.5 * torch.logdet(2 * math.pi * math.e * cov).item()
    m = density.make("gaussian", 3)
    opt = None
    for _ in range(15):
        opt = density.fit(m, train, batch_size=512, lr=2e-2, optimizer=opt).optimizer
    assert abs(density.cross_entropy(m, test) - true_entropy) < 0.05


@pytest.mark.parametrize("dim", [2, 3, 6])
def test_nsf_on_a_uniform_box_approaches_log_volume(dim: int) -> None:
    """Cross-entropy of a fitted NSF on held-out uniform samples is an upper bound of the entropy
    log(volume): it must come within 0.3 nats, and not fall below it beyond estimation noise."""
    torch.manual_seed(dim)
    lo = torch.linspace(-1.0, 0.5, dim)
    hi = lo + torch.linspace(1.0, 3.0, dim)
    log_volume = torch.log(hi - lo).sum().item()
    train = lo + (hi - lo) * torch.rand(8000, dim)
    test = lo + (hi - lo) * torch.rand(8000, dim)
    m = density.make("nsf", dim, hidden_features=32, num_layers=3, tail_bound=3.0)
    opt = None
    for _ in range(25):
        opt = density.fit(m, train, batch_size=1024, lr=1e-2, optimizer=opt).optimizer
    ce = density.cross_entropy(m, test)
    noise = 3 * density.log_prob_batched(m, test).std().item() / math.sqrt(test.shape[0])
    assert log_volume - noise <= ce < log_volume + 0.3, (ce, log_volume)


def test_flexible_models_beat_a_gaussian_on_separated_clusters() -> None:
    g = torch.Generator().manual_seed(2)
    centres = torch.tensor([[-6.0, -6.0], [6.0, -6.0], [0.0, 7.0]])
    def sample(n: int) -> torch.Tensor:
        return centres[torch.randint(3, (n,), generator=g)] + 0.5 * torch.randn(n, 2, generator=g)
    train, test = sample(6000), sample(4000)
    scores = {}
    for name, hp, lr in [("gaussian", {}, 2e-2), ("mixture", {"num_mixtures": 6}, 2e-2),
                         ("maf", {"num_layers": 3, "hidden_features": 32}, 3e-3),
                         ("nsf", {"num_layers": 3, "hidden_features": 32}, 3e-3)]:
        torch.manual_seed(0)
        m = density.make(name, 2, **hp)
        opt = None
        for _ in range(10):
            opt = density.fit(m, train, batch_size=512, lr=lr, optimizer=opt).optimizer
        scores[name] = density.cross_entropy(m, test)
    for name in ("mixture", "maf", "nsf"):
        assert scores[name] < scores["gaussian"] - 0.5, scores


def test_masked_fit_ignores_masked_rows() -> None:
    """Rows masked out (NaN, or far outliers) change neither the standardisation nor the fit."""
    x = _data(256)
    junk = torch.full((64, DIM), float("nan"))
    junk[::2] = 1e9
    both = torch.cat([x, junk])
    mask = torch.cat([torch.ones(256, dtype=torch.bool), torch.zeros(64, dtype=torch.bool)])
    a = density.make("gaussian", DIM)
    b = density.make("gaussian", DIM)
    g1, g2 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    density.fit(a, x, batch_size=256, generator=g1)
    density.fit(b, both, mask=mask, batch_size=320, generator=g2)
    torch.testing.assert_close(a.loc, b.loc)
    torch.testing.assert_close(a.scale, b.scale)
    assert torch.isfinite(b.log_prob(x)).all()
    torch.testing.assert_close(a.log_prob(x), b.log_prob(x), atol=1e-4, rtol=1e-4)


# -- the exact solvers ----------------------------------------------------------------------------------
def test_closed_form_gaussian_is_the_sample_mean_and_covariance_and_its_entropy() -> None:
    """N(mu, A A^T) in 4-D, 10^5 states to fit and 10^5 held out: the fitted mean and covariance are the
    train part's (1/n covariance, up to float32 rounding), and the held-out cross-entropy is the closed form
    0.5 log det(2 pi e Sigma) within 0.01 nats (the held-out mean's standard error is sqrt(4/2/10^5) =
    0.0045; measured error 0.0012 for this seed)."""
    g = torch.Generator().manual_seed(11)
    a = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.8, 0.5, 0.0, 0.0], [-0.3, 0.2, 2.0, 0.0], [0.1, -1.0, 0.4, 0.3]])
    sample = lambda n: torch.randn(n, 4, generator=g) @ a.T + torch.tensor([3.0, -1.0, 0.5, 20.0])  # noqa: E731
    train, held_out = sample(100_000), sample(100_000)
    m = density.make("gaussian", 4)
    result = density.fit(m, train, epochs=3, lr=123.0)  # Adam's settings are unused
    assert result.losses.shape == (1,) and result.optimizer is None
    with torch.no_grad():
        mean = m.loc + m.scale * m.mean
        lower = m.scale[:, None] * _cholesky_factor(m.chol_raw)
    x = train.double()
    cov = (x - x.mean(0)).T @ (x - x.mean(0)) / x.shape[0]
    torch.testing.assert_close(mean.double(), x.mean(0), rtol=0, atol=1e-5)
    torch.testing.assert_close((lower @ lower.T).double(), cov, rtol=1e-4, atol=1e-5)
    # The solver's loss is the train part's mean NLL.
    assert float(result.losses[0]) == pytest.approx(density.cross_entropy(m, train), abs=1e-4)
    true_entropy = 0.5 * torch.logdet(2 * math.pi * math.e * (a @ a.T).double()).item()
    assert abs(density.cross_entropy(m, held_out) - true_entropy) < 0.01


def test_closed_form_gaussian_with_a_singular_covariance_and_data_parallel() -> None:
    """Points on a line in 2-D: the covariance is singular, the floor keeps the fit finite, at a standard
    deviation of sqrt(1e-6) = 1e-3 of the data's across the line. Data-parallel sums (``reduce``) over two
    processes holding the same rows give the fit of the rows twice over."""
    t = torch.linspace(-1.0, 1.0, 1000)
    line = torch.stack([t, 2 * t + 1], 1)
    m = density.make("gaussian", 2)
    density.fit(m, line)
    lp = m.log_prob(line)
    assert torch.isfinite(lp).all()
    with torch.no_grad():
        cov = _cholesky_factor(m.chol_raw) @ _cholesky_factor(m.chol_raw).T  # standardised coordinates
    smallest = torch.linalg.eigvalsh(cov.double())[0].item()
    assert smallest == pytest.approx(1e-6, rel=0.05)

    x = _data(300)
    a, b = density.make("gaussian", DIM), density.make("gaussian", DIM)
    density.fit(a, x, reduce=lambda v: 2 * v)
    density.fit(b, torch.cat([x, x]))
    torch.testing.assert_close(a.log_prob(x), b.log_prob(x), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="data-parallel"):
        density.fit(density.make("mixture", DIM, num_mixtures=2), x, reduce=lambda v: 2 * v)


def _two_clusters(n: int, g: torch.Generator) -> torch.Tensor:
    """0.3 N((-3, 0), diag(1, 0.25)) + 0.7 N((2, 1), [[0.5, 0.3], [0.3, 0.4]]) in 2-D."""
    first = torch.rand(n, generator=g) < 0.3
    eps = torch.randn(n, 2, generator=g)
    a = eps * torch.tensor([1.0, 0.5]) + torch.tensor([-3.0, 0.0])
    chol = torch.linalg.cholesky(torch.tensor([[0.5, 0.3], [0.3, 0.4]]))
    b = eps @ chol.T + torch.tensor([2.0, 1.0])
    return torch.where(first[:, None], a, b)


def _components(m: density.DensityModel) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(weights (k,), means (k, 2), covariances (k, 2, 2)) of a fitted mixture in raw coordinates, sorted by
    the means' x."""
    with torch.no_grad():
        weights = torch.softmax(m.logits, -1)
        means = m.loc + m.scale * m.means
        lower = m.scale[:, None] * _cholesky_factor(m.chol_raw)
        order = torch.argsort(means[:, 0])
    return weights[order], means[order], (lower @ lower.transpose(1, 2))[order]


def test_em_mixture_recovers_two_components_and_beats_adam() -> None:
    """EM on 8,000 draws of a 2-component 2-D mixture recovers the weights (0.3, 0.7) within 0.02, the
    means within 0.06 and the covariances within 0.06 (a few standard errors at this size); its likelihood
    never falls from one iteration to the next, and on the train states it is at least Adam's (40 epochs at
    lr 1e-2, the same model), on held-out states as good up to noise. A mask drops rows exactly: the masked fit equals the fit
    of the kept rows."""
    g = torch.Generator().manual_seed(12)
    train, held_out = _two_clusters(8000, g), _two_clusters(8000, g)
    torch.manual_seed(0)
    em = density.make("mixture", 2, num_mixtures=2)
    result = density.fit(em, train, generator=torch.Generator().manual_seed(0))
    assert result.losses.shape == (100,) and (torch.diff(result.losses) <= 1e-5).all()
    weights, means, covs = _components(em)
    torch.testing.assert_close(weights, torch.tensor([0.3, 0.7]), rtol=0, atol=0.02)
    torch.testing.assert_close(means, torch.tensor([[-3.0, 0.0], [2.0, 1.0]]), rtol=0, atol=0.06)
    torch.testing.assert_close(covs, torch.tensor([[[1.0, 0.0], [0.0, 0.25]], [[0.5, 0.3], [0.3, 0.4]]]),
                               rtol=0, atol=0.06)
    torch.manual_seed(0)
    adam = density.make("mixture", 2, num_mixtures=2, solver="adam")
    density.fit(adam, train, epochs=40, batch_size=256, lr=1e-2, generator=torch.Generator().manual_seed(0))
    # EM maximises the train likelihood; held out the two fits are equal up to that sample's noise
    # (measured: train 2.4665 against Adam's 2.4672, held out 2.4599 against 2.4596)
    assert density.cross_entropy(em, train) <= density.cross_entropy(adam, train)
    assert density.cross_entropy(em, held_out) <= density.cross_entropy(adam, held_out) + 0.005
    # masked rows (NaN, far outliers) change nothing but the seeding's draws: the same optimum
    junk = torch.full((500, 2), float("nan"))
    junk[::2] = 1e6
    masked = density.make("mixture", 2, num_mixtures=2)
    keep = torch.cat([torch.ones(8000, dtype=torch.bool), torch.zeros(500, dtype=torch.bool)])
    density.fit(masked, torch.cat([train, junk]), mask=keep, generator=torch.Generator().manual_seed(1))
    for got, want in zip(_components(masked), _components(em)):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-3)


def test_em_with_one_component_is_the_closed_form_gaussian() -> None:
    """A 1-component mixture's EM fit is the Gaussian's closed form: the same log-densities."""
    x = _data(2000)
    one = density.make("mixture", DIM, num_mixtures=1, em_iterations=3)
    gauss = density.make("gaussian", DIM)
    density.fit(one, x)
    density.fit(gauss, x)
    torch.testing.assert_close(one.log_prob(x), gauss.log_prob(x), rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="solver must be one of"):
        density.make("gaussian", 2, solver="sgd")


# Points far from data near the origin with unit spread, in 5-D: every coordinate at +-1e3 (the MAF's
# -inf of issue 21), then farther, to the edge of float32, and mixed.
FAR_DIM = 5
FAR = torch.tensor([[1e3] * FAR_DIM, [-1e3] * FAR_DIM, [1e6] * FAR_DIM, [1e12] * FAR_DIM, [1e20] * FAR_DIM,
                    [3e38] * FAR_DIM, [-3e38, 3e38, 0.0, 1.0, 1e30]])


@pytest.mark.parametrize("name", list(SMALL) + ["nsf-zuko", "maf-paper"])
def test_log_prob_is_finite_however_far(name: str) -> None:
    """Every registered model: finite log-densities (neither -inf nor NaN) at any finite point, lower far
    away than at the data; the guard leaves points near the data as the model scores them."""
    torch.manual_seed(0)
    dim = 3 if name == "grid" else FAR_DIM  # the grid's table holds cells^dim entries: dim <= 3
    if name == "nsf-zuko":
        model = density.make("nsf", FAR_DIM, backend="zuko", **SMALL["nsf"])
    elif name == "maf-paper":  # the paper's size, where nflows' layers overflowed
        model = density.make("maf", FAR_DIM)
    else:
        model = density.make(name, dim, **SMALL[name])
    x = torch.randn(512, dim, generator=torch.Generator().manual_seed(1))
    far_points = FAR[:, :dim]
    density.fit(model, x, epochs=1, batch_size=128, lr=1e-3)
    with torch.no_grad():
        near, far = model.log_prob(x[:16]), model.log_prob(far_points)
        unguarded = model._log_prob(model.standardize(x[:16])) - torch.log(model.scale).sum()
    assert torch.isfinite(far).all(), far
    assert (far < near.min()).all() and (far >= density.base.LOG_PROB_FLOOR).all()
    torch.testing.assert_close(near, unguarded)
    nan_row = torch.cat([x[:2], torch.full((1, dim), float("nan"))])
    with pytest.raises(ValueError, match=rf"{model.name}: log_prob got 1 of 3 input rows with NaN or inf"):
        model.log_prob(nan_row)
    with pytest.raises(ValueError, match="NaN or inf"):
        model.log_prob(torch.full((1, dim), float("inf")))
    unchecked = model.log_prob(nan_row, check_finite=False)  # the hot paths' form: NaN in, NaN out, row by row
    assert torch.isnan(unchecked[2])
    torch.testing.assert_close(unchecked[:2], model.log_prob(x[:2]))


def _spline_params(shape: tuple[int, ...], k: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
    return tuple((2 * torch.randn(*shape, n, generator=g)).requires_grad_() for n in (k, k, k - 1))


def test_static_spline_is_nflows_spline_bit_for_bit() -> None:
    """rq_spline_forward against nflows' own spline on inputs inside and outside the bound: the same
    outputs and log-slopes exactly, the same gradients to float rounding (the NSF's layers use it in place
    of nflows')."""
    from nflows.transforms.splines.rational_quadratic import unconstrained_rational_quadratic_spline

    from chronogem.density.flows import rq_spline_forward

    g = torch.Generator().manual_seed(0)
    x = torch.cat([4 * torch.randn(500, 3, generator=g), torch.tensor([[-5.0, 5.0, 0.0], [-7.0, 9.0, -5.0],
                                                                      [-3.0, 3.0, 3.0]])])  # at the bound too
    results = []
    for fn in (rq_spline_forward, unconstrained_rational_quadratic_spline):
        w, h, d = _spline_params(tuple(x.shape), 6, torch.Generator().manual_seed(1))
        kwargs = dict(bound=3.0) if fn is rq_spline_forward else dict(tail_bound=3.0)
        y, log_slope = fn(x, w, h, d, **kwargs)
        (y.sum() + log_slope.sum()).backward()
        results.append((y, log_slope, w.grad, h.grad, d.grad))
    assert (x.abs() > 3).any() and (x.abs() <= 3).any()
    (y, log_slope, *grads), (y_nf, log_slope_nf, *grads_nf) = results
    assert torch.equal(y, y_nf) and torch.equal(log_slope, log_slope_nf)
    for ours, theirs in zip(grads, grads_nf):  # the backward graphs differ (cat and where, against indexing)
        assert torch.allclose(ours, theirs, rtol=1e-5, atol=1e-4)


def test_nsf_layers_are_nflows_layers_and_sample_by_their_inverse() -> None:
    """The NSF's layer against nflows' own layer with the same weights (sliced parameter views, one bin
    too): the same log-density, exactly; and sampling (nflows' inverse) inverts the layer's forward."""
    from nflows.transforms.autoregressive import MaskedPiecewiseRationalQuadraticAutoregressiveTransform as Theirs

    from chronogem.density.flows import _static_spline_class

    g = torch.Generator().manual_seed(3)
    x = torch.cat([2 * torch.randn(300, 3, generator=g), torch.tensor([[-6.0, 2.0, 9.0]])])
    for bins in (1, 8):
        kwargs = dict(features=3, hidden_features=16, num_bins=bins, tails="linear", tail_bound=3.0, num_blocks=2)
        torch.manual_seed(0)
        theirs = Theirs(**kwargs)
        with torch.no_grad():
            for p in theirs.parameters():
                p.add_(0.05 * torch.randn(p.shape, generator=g))  # moderate slopes: float32 inverts them to 1e-4
        ours = _static_spline_class()(**kwargs)
        ours.load_state_dict(theirs.state_dict())
        (y, lad), (y_nf, lad_nf) = ours(x), theirs(x)
        assert torch.equal(y, y_nf) and torch.equal(lad, lad_nf)
        back, _ = ours.inverse(y.detach())
        assert torch.allclose(back, x, atol=1e-4)


def test_static_spline_is_a_monotone_bijection_of_the_bound_with_its_log_slope() -> None:
    """Closed-form properties: the ends of [-bound, bound] map onto themselves, the map increases, its
    log-slope is the log of its derivative (autograd's, in float64), and outside it is the identity
    (log-slope 0)."""
    from chronogem.density.flows import rq_spline_forward

    g = torch.Generator().manual_seed(2)
    x = torch.linspace(-2.0, 2.0, 4001, dtype=torch.float64, requires_grad=True)
    w, h, d = (p.detach().double()[:1].expand(len(x), -1) for p in _spline_params((1,), 5, g))
    y, log_slope = rq_spline_forward(x, w, h, d, bound=2.0)
    y.sum().backward()
    assert y[0].item() == pytest.approx(-2.0, abs=1e-12) and y[-1].item() == pytest.approx(2.0, abs=1e-12)
    assert (torch.diff(y) > 0).all()
    assert torch.allclose(torch.log(x.grad), log_slope.detach(), atol=1e-9)
    far = torch.tensor([-9.0, -2.5, 2.5, 30.0], dtype=torch.float64)
    y_far, log_far = rq_spline_forward(far, w[:4], h[:4], d[:4], bound=2.0)
    assert torch.equal(y_far, far) and torch.equal(log_far, torch.zeros(4, dtype=torch.float64))


def test_nflows_nsf_log_prob_traces_as_one_graph_and_compiles_to_the_eager_fit() -> None:
    """nflows' NSF (the maze's density) traces whole for torch.compile (fullgraph: a graph break fails, as
    nflows' own boolean-indexed spline does), and the fit step traced by dynamo gives the eager step's
    losses and parameters."""
    x = _data(256)
    torch.manual_seed(0)
    m = density.make("nsf", x.shape[1], hidden_features=8, num_layers=2, backend="nflows", lr=1e-2)
    m.set_standardization(x)
    traced = torch.compile(lambda v: m.log_prob(v, check_finite=False), fullgraph=True, backend="eager")
    assert torch.allclose(traced(x), m.log_prob(x), atol=1e-5)
    losses, params = [], []
    for compiled in (False, True):
        torch.manual_seed(0)
        m = density.make("nsf", x.shape[1], hidden_features=8, num_layers=2, backend="nflows", lr=1e-2)
        m.set_standardization(x)
        opt = density.make_optimizer(m)
        step = torch.compile(density.fit_step, backend="eager") if compiled else density.fit_step
        losses.append([float(step(m, opt, x)) for _ in range(3)])
        params.append(torch.cat([p.detach().flatten() for p in m.parameters()]))
    assert losses[0] == pytest.approx(losses[1], rel=1e-5)
    # 1e-4 is a hundredth of one Adam step at lr 1e-2: Adam divides by the gradient's running scale, so a
    # rounding difference in a near-zero gradient moves its parameter by more than the rounding (1.2e-5
    # seen on an AMD EPYC, 2026-12-24); a traced step that differed would be off by whole steps
    assert torch.allclose(params[0], params[1], atol=1e-4)


def test_the_grid_is_a_normalised_histogram_of_its_rows() -> None:
    """Closed forms of the smoothed histogram: with no kernel, a cell's density is its share of the rows
    over its area; with a kernel, a uniform spread over a box has density 1 / area inside it; the table
    integrates to one over the grid; counts summed over processes (``reduce``) give the fit of all rows
    together; and a table of cells^4 is refused."""
    g = torch.Generator().manual_seed(3)
    x = torch.rand(40000, 2, generator=g) * torch.tensor([10.0, 2.0]) + torch.tensor([5.0, -1.0])
    raw = density.make("grid", 2, cells=64, bandwidth=0.0, floor=1e-6)
    density.fit(raw, x)
    z = raw.standardize(x)
    width = 2 * raw.config.extent / raw.config.cells
    cell_of = ((z + raw.config.extent) / width).long()
    same = (cell_of == cell_of[0]).all(-1)
    area = width**2 * float(raw.scale.prod())
    expected = (1 - 1e-6) * same.float().mean() / area + 1e-6 / (64 * 64 * area)
    assert float(raw.log_prob(x[:1])[0]) == pytest.approx(math.log(expected), rel=1e-5)
    assert float((raw.table.exp() * width**2).sum()) == pytest.approx(1.0, rel=1e-5)

    smooth = density.make("grid", 2, cells=128, bandwidth=1.0)
    density.fit(smooth, x)
    inner = torch.rand(2000, 2, generator=g) * torch.tensor([8.0, 1.6]) + torch.tensor([6.0, -0.8])
    assert smooth.log_prob(inner).mean().item() == pytest.approx(-math.log(20.0), abs=0.03)
    outside = torch.tensor([[20.0, 0.0], [10.0, 4.0]])  # beyond the rows, still on the grid or past it
    assert (smooth.log_prob(outside) < -math.log(20.0) - 4).all()

    halves = density.make("grid", 2, cells=64, bandwidth=1.0)
    halves.set_standardization(x)
    z, other = raw.standardize(x[:20000]), raw.standardize(x[20000:])
    whole = density.make("grid", 2, cells=64, bandwidth=1.0)
    whole.set_standardization(x)
    whole.fit_exactly(torch.cat([z, other]), torch.ones(40000))
    peer = density.make("grid", 2, cells=64, bandwidth=1.0)
    peer_counts = {}

    def reduce(counts: torch.Tensor) -> torch.Tensor:  # a second process holding the other half
        peer.fit_exactly(other, torch.ones(20000), reduce=lambda c: peer_counts.setdefault("c", c))
        return counts + peer_counts["c"]

    halves.fit_exactly(z, torch.ones(20000), reduce=reduce)
    torch.testing.assert_close(halves.table, whole.table)
    with pytest.raises(ValueError, match="dim <= 3"):
        density.make("grid", 4)
