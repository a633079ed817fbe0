"""Normalising flows: RealNVP, MAF and NSF, built from nflows (the project's flow library), plus NSF from
zuko as a selectable backend.

"Hidden layers per layer 500 x 500" in the paper's table is one network per flow layer with two hidden
layers of that width; nflows expresses it as residual MADE/coupling networks with two blocks.

NSF is autoregressive (a masked rational-quadratic spline per coordinate), so its log_prob is one network
pass while sampling takes ``dim`` passes. Splines model [-tail_bound, tail_bound] and are the identity
outside (linear tails), so log_prob stays finite for points far from the data.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import torch
import torch.nn.functional as F

from chronogem import validate
from chronogem.density.base import DensityModel, gaussian_log_prob


def _nflows_flow(transforms: list, dim: int):
    from nflows.distributions.normal import StandardNormal
    from nflows.flows.base import Flow
    from nflows.transforms.base import CompositeTransform

    return Flow(CompositeTransform(transforms), StandardNormal([dim]))


class _NflowsModel(DensityModel):
    """Shared wrapper around an ``nflows.flows.Flow`` held as ``self.flow``."""

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        return self.flow.log_prob(z)

    def _sample(self, n: int) -> torch.Tensor:
        return self.flow.sample(n)


@dataclasses.dataclass(frozen=True)
class RealNVPConfig:
    """RealNVP (affine coupling), defaults from the paper's selected configuration."""

    num_layers: int = 8
    """Coupling layers (alternating masks; >= 1)."""

    hidden_features: int = 500
    """Width of the coupling networks (>= 1)."""

    num_blocks: int = 2
    """Residual blocks per coupling network (>= 1)."""

    lr: float = 5e-4
    """Adam learning rate (> 0)."""

    batch_size: int = 64
    """Minibatch size (>= 1)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_layers", "hidden_features", "num_blocks", "batch_size")
        validate.positive(self, "lr")


class RealNVP(_NflowsModel):
    name = "realnvp"

    def __init__(self, dim: int, config: RealNVPConfig = RealNVPConfig()):
        super().__init__(dim, config)
        if dim < 2:
            raise ValueError("realnvp: coupling layers need dim >= 2")
        from nflows.flows.realnvp import SimpleRealNVP

        self.flow = SimpleRealNVP(dim, config.hidden_features, config.num_layers, config.num_blocks)


@dataclasses.dataclass(frozen=True)
class MAFConfig:
    """Masked autoregressive flow (affine), defaults from the paper's selected configuration."""

    num_layers: int = 6
    """Autoregressive layers (with order reversal in between; >= 1)."""

    hidden_features: int = 500
    """Width of each layer's MADE (>= 1)."""

    num_blocks: int = 2
    """Residual blocks per MADE (>= 1)."""

    lr: float = 5e-4
    """Adam learning rate (> 0)."""

    batch_size: int = 128
    """Minibatch size (>= 1)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_layers", "hidden_features", "num_blocks", "batch_size")
        validate.positive(self, "lr")


class MAF(_NflowsModel):
    """nflows' masked autoregressive flow (``MaskedAutoregressiveFlow``'s layers: a reversal, then an affine
    MADE layer, ``num_layers`` times), with each layer bounded far from the data (``_bounded_maf_layer``)."""

    name = "maf"

    def __init__(self, dim: int, config: MAFConfig = MAFConfig()):
        super().__init__(dim, config)
        from nflows.transforms.permutations import ReversePermutation

        transforms = []
        for _ in range(config.num_layers):
            transforms.append(ReversePermutation(dim))
            transforms.append(_bounded_maf_layer(dim, config.hidden_features, config.num_blocks))
        self.flow = _nflows_flow(transforms, dim)


# nflows' affine MADE layer y = scale(x) * x + shift(x) has an unbounded scale (softplus) and shift (a ReLU
# network of the inputs): far from the data both grow with the input, every layer multiplies it, and six
# layers overflow float32 (log_prob -inf at 1e3 in 5-D, then NaN from inf - inf). The bounded layer feeds
# its network the inputs clamped to [-_CONDITIONER_BOUND, _CONDITIONER_BOUND] and keeps the scale in
# [1e-3, 1e3] (nflows' own floor, mirrored). Any function of the preceding coordinates is a valid
# conditioner and the Jacobian stays triangular with the scales on its diagonal, so the density is still
# exactly normalised; standardised training data (|z| <= sqrt(rows)) stay inside the bounds in practice.
_CONDITIONER_BOUND = 50.0


def _bounded_maf_layer(dim: int, hidden_features: int, num_blocks: int):
    return _bounded_affine_class()(features=dim, hidden_features=hidden_features, num_blocks=num_blocks)


@functools.cache
def _bounded_affine_class() -> type:
    """The bounded layer's class, made on first use (nflows is imported only by the models that use it)."""
    from nflows.transforms.autoregressive import MaskedAffineAutoregressiveTransform

    class BoundedMaskedAffine(MaskedAffineAutoregressiveTransform):
        def forward(self, inputs: torch.Tensor, context: torch.Tensor | None = None):
            params = self.autoregressive_net(inputs.clamp(-_CONDITIONER_BOUND, _CONDITIONER_BOUND), context)
            return self._elementwise_forward(inputs, params)

        def inverse(self, inputs: torch.Tensor, context: torch.Tensor | None = None):
            outputs, logabsdet = torch.zeros_like(inputs), None
            for _ in range(inputs.shape[-1]):  # one coordinate more is exact per pass
                params = self.autoregressive_net(outputs.clamp(-_CONDITIONER_BOUND, _CONDITIONER_BOUND), context)
                outputs, logabsdet = self._elementwise_inverse(inputs, params)
            return outputs, logabsdet

        def _scale_and_shift(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            unconstrained, shift = self._unconstrained_scale_and_shift(params)
            scale = (torch.nn.functional.softplus(unconstrained) + self._epsilon).clamp(max=1.0 / self._epsilon)
            return scale, shift

        def _elementwise_forward(self, inputs: torch.Tensor, params: torch.Tensor):
            scale, shift = self._scale_and_shift(params)
            return scale * inputs + shift, torch.log(scale).sum(-1)

        def _elementwise_inverse(self, inputs: torch.Tensor, params: torch.Tensor):
            scale, shift = self._scale_and_shift(params)
            return (inputs - shift) / scale, -torch.log(scale).sum(-1)

    return BoundedMaskedAffine


@dataclasses.dataclass(frozen=True)
class NSFConfig:
    """Neural spline flow (autoregressive rational-quadratic splines). Defaults are the paper's selected
    configuration; ChronoGEM's default is ``hidden_features=512, lr=3e-5, batch_size=2048``."""

    num_layers: int = 8
    """Autoregressive spline layers (with order reversal in between; >= 1)."""

    hidden_features: int = 500
    """Width of each layer's network (>= 1)."""

    num_blocks: int = 2
    """Residual blocks (nflows) or hidden layers (zuko) per layer network (>= 1)."""

    num_bins: int = 8
    """Spline bins per coordinate (>= 1)."""

    tail_bound: float = 5.0
    """Splines act on [-tail_bound, tail_bound] of the standardised data (> 0); identity outside."""

    backend: str = "nflows"
    """"nflows" or "zuko": which library's NSF to build. zuko's has one network per layer with
    ``num_blocks`` plain hidden layers, so it has fewer parameters at the same width."""

    lr: float = 5e-4
    """Adam learning rate (> 0)."""

    batch_size: int = 128
    """Minibatch size (>= 1)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_layers", "hidden_features", "num_blocks", "num_bins", "batch_size")
        validate.positive(self, "tail_bound", "lr")
        validate.one_of(self, "backend", ("nflows", "zuko"))


class NflowsNSF(_NflowsModel):
    """NSF from nflows (``NSFConfig.backend`` "nflows"): its autoregressive spline layers with residual
    networks, evaluated through ``rq_spline_forward`` (every element, the tails chosen by ``torch.where``),
    so that torch.compile traces it; order reversal between layers."""

    name = "nsf"

    def __init__(self, dim: int, config: NSFConfig = NSFConfig()):
        super().__init__(dim, config)
        self.flow = _nflows_nsf(dim, config)


class ZukoNSF(DensityModel):
    """NSF from zuko (``NSFConfig.backend`` "zuko"): one network of ``num_blocks`` plain hidden layers per
    transform. zuko's splines act on [-5, 5]: the data is rescaled so that ``tail_bound`` maps onto it (an
    affine map, whose log-Jacobian is added)."""

    name = "nsf"

    def __init__(self, dim: int, config: NSFConfig = NSFConfig()):
        super().__init__(dim, config)
        import zuko

        self.flow = zuko.flows.NSF(features=dim, transforms=config.num_layers, bins=config.num_bins,
                                   hidden_features=[config.hidden_features] * config.num_blocks)
        self._scale = 5.0 / config.tail_bound

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        s = self._scale
        return self.flow().log_prob(z * s) + z.shape[-1] * torch.log(torch.tensor(s, device=z.device))

    def _sample(self, n: int) -> torch.Tensor:
        return self.flow().sample((n,)) / self._scale


def NSF(dim: int, config: NSFConfig = NSFConfig()) -> DensityModel:  # noqa: N802  (the registry's constructor)
    """The neural spline flow of ``config.backend``: ``NflowsNSF`` or ``ZukoNSF``."""
    return (NflowsNSF if config.backend == "nflows" else ZukoNSF)(dim, config)


def _nflows_nsf(dim: int, config: NSFConfig):
    from nflows.transforms.permutations import ReversePermutation

    transforms = []
    for _ in range(config.num_layers):
        transforms.append(
            _static_spline_class()(
                features=dim, hidden_features=config.hidden_features, num_bins=config.num_bins,
                tails="linear", tail_bound=config.tail_bound, num_blocks=config.num_blocks,
            )
        )
        transforms.append(ReversePermutation(dim))
    return _nflows_flow(transforms, dim)


def rq_spline_forward(
    x: torch.Tensor, widths: torch.Tensor, heights: torch.Tensor, derivatives: torch.Tensor, bound: float,
    min_width: float = 1e-3, min_height: float = 1e-3, min_derivative: float = 1e-3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The monotone rational-quadratic spline (Durkan et al., 2019) with linear tails, forward: x (...,)
    through bins of [-bound, bound] parameterised per element by unnormalised ``widths`` and ``heights``
    (..., K) and interior knot ``derivatives`` (..., K - 1), the knots at the ends having slope 1; the
    identity outside. Returns y (...,) and log dy/dx (...,).

    The same arithmetic as nflows' ``unconstrained_rational_quadratic_spline``, in the same order (its
    results bit for bit), but computed on every element, the clamped input inside, and the tails chosen
    by ``torch.where``: nflows gathers the elements inside the interval by boolean indexing, a
    data-dependent shape that ``torch.compile`` cannot trace, and checks the interval on the host."""
    k = widths.shape[-1]
    column = widths[..., :1]  # (..., 1): a template for constant columns (derivatives is empty when K = 1)
    edge = torch.full_like(column, math.log(math.exp(1 - min_derivative) - 1))
    slopes = min_derivative + F.softplus(torch.cat([edge, derivatives, edge], dim=-1))  # (..., K + 1)

    def knots(unnormalised: torch.Tensor, floor: float) -> torch.Tensor:  # (..., K + 1), from -bound to bound
        share = floor + (1 - floor * k) * F.softmax(unnormalised, dim=-1)
        inner = (2 * bound) * torch.cumsum(share, dim=-1)[..., :-1] - bound
        ends = torch.full_like(column, bound)
        return torch.cat([-ends, inner, ends], dim=-1)

    xs, ys = knots(widths, min_width), knots(heights, min_height)
    bin_w, bin_h = xs[..., 1:] - xs[..., :-1], ys[..., 1:] - ys[..., :-1]
    inside = (x >= -bound) & (x <= bound)
    xc = x.clamp(-bound, bound)
    index = (xc[..., None] >= xs[..., 1:-1]).sum(-1, keepdim=True)  # the bin holding xc, 0 .. K - 1

    def at(t: torch.Tensor) -> torch.Tensor:
        return t.gather(-1, index)[..., 0]

    x0, w, y0, h = at(xs), at(bin_w), at(ys), at(bin_h)
    delta, d0, d1 = at(bin_h / bin_w), at(slopes[..., :-1]), at(slopes[..., 1:])
    theta = (xc - x0) / w
    mixed = theta * (1 - theta)
    denominator = delta + (d0 + d1 - 2 * delta) * mixed
    y = y0 + h * (delta * theta.pow(2) + d0 * mixed) / denominator
    slope_numerator = delta.pow(2) * (d1 * theta.pow(2) + 2 * delta * mixed + d0 * (1 - theta).pow(2))
    log_slope = torch.log(slope_numerator) - 2 * torch.log(denominator)
    return torch.where(inside, y, x), torch.where(inside, log_slope, torch.zeros_like(log_slope))


@functools.cache
def _static_spline_class() -> type:
    """nflows' autoregressive spline layer with its forward pass (log_prob, the fit) through
    ``rq_spline_forward``, so that the NSF's fit step and scoring compile (``torch.compile``); sampling (the
    inverse) stays nflows'. Made on first use (nflows is imported only by the models that use it)."""
    from nflows.transforms.autoregressive import MaskedPiecewiseRationalQuadraticAutoregressiveTransform

    class StaticSplineLayer(MaskedPiecewiseRationalQuadraticAutoregressiveTransform):
        def _elementwise_forward(self, inputs: torch.Tensor, params: torch.Tensor):
            if self.tails != "linear":  # the only tails rq_spline_forward has (and the only ones NSF builds)
                raise NotImplementedError(f"StaticSplineLayer: tails={self.tails!r}")
            p = params.view(inputs.shape[0], inputs.shape[1], self._output_dim_multiplier())
            k = self.num_bins
            widths, heights = p[..., :k], p[..., k:2 * k]
            # As nflows does (its MADE has no such attribute, so neither divides).
            scale = getattr(self.autoregressive_net, "hidden_features", None)
            if scale is not None:
                widths, heights = widths / math.sqrt(scale), heights / math.sqrt(scale)
            y, log_slope = rq_spline_forward(inputs, widths, heights, p[..., 2 * k:], self.tail_bound,
                                             self.min_bin_width, self.min_bin_height, self.min_derivative)
            return y, log_slope.sum(-1)

    return StaticSplineLayer


__all__ = ["MAF", "NSF", "RealNVP", "gaussian_log_prob", "rq_spline_forward"]
