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

import torch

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
    """Coupling layers (alternating masks)."""

    hidden_features: int = 500
    """Width of the coupling networks."""

    num_blocks: int = 2
    """Residual blocks per coupling network."""

    lr: float = 5e-4
    """Adam learning rate."""

    batch_size: int = 64
    """Minibatch size."""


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
    """Autoregressive layers (with order reversal in between)."""

    hidden_features: int = 500
    """Width of each layer's MADE."""

    num_blocks: int = 2
    """Residual blocks per MADE."""

    lr: float = 5e-4
    """Adam learning rate."""

    batch_size: int = 128
    """Minibatch size."""


class MAF(_NflowsModel):
    name = "maf"

    def __init__(self, dim: int, config: MAFConfig = MAFConfig()):
        super().__init__(dim, config)
        from nflows.flows.autoregressive import MaskedAutoregressiveFlow

        self.flow = MaskedAutoregressiveFlow(dim, config.hidden_features, config.num_layers, config.num_blocks)


@dataclasses.dataclass(frozen=True)
class NSFConfig:
    """Neural spline flow (autoregressive rational-quadratic splines). Defaults are the paper's selected
    configuration; ChronoGEM's default is ``hidden_features=512, lr=3e-5, batch_size=2048``."""

    num_layers: int = 8
    """Autoregressive spline layers (with order reversal in between)."""

    hidden_features: int = 500
    """Width of each layer's network."""

    num_blocks: int = 2
    """Residual blocks (nflows) or hidden layers (zuko) per layer network."""

    num_bins: int = 8
    """Spline bins per coordinate."""

    tail_bound: float = 5.0
    """Splines act on [-tail_bound, tail_bound] of the standardised data; identity outside."""

    backend: str = "nflows"
    """"nflows" or "zuko": which library's NSF to build. zuko's has one network per layer with
    ``num_blocks`` plain hidden layers, so it has fewer parameters at the same width."""

    lr: float = 5e-4
    """Adam learning rate."""

    batch_size: int = 128
    """Minibatch size."""


class NSF(DensityModel):
    name = "nsf"

    def __init__(self, dim: int, config: NSFConfig = NSFConfig()):
        super().__init__(dim, config)
        if config.backend == "nflows":
            self.flow = _nflows_nsf(dim, config)
        elif config.backend == "zuko":
            import zuko

            self.flow = zuko.flows.NSF(
                features=dim, transforms=config.num_layers, bins=config.num_bins,
                hidden_features=[config.hidden_features] * config.num_blocks,
            )
            self._zuko_bound = config.tail_bound
        else:
            raise ValueError(f"nsf: backend must be 'nflows' or 'zuko', got {config.backend!r}")

    def _log_prob(self, z: torch.Tensor) -> torch.Tensor:
        if self.config.backend == "nflows":
            return self.flow.log_prob(z)
        # zuko's splines act on [-5, 5]; rescale so tail_bound maps onto it (an affine map: add its log-Jacobian).
        s = 5.0 / self._zuko_bound
        return self.flow().log_prob(z * s) + z.shape[-1] * torch.log(torch.tensor(s, device=z.device))

    def _sample(self, n: int) -> torch.Tensor:
        if self.config.backend == "nflows":
            return self.flow.sample(n)
        return self.flow().sample((n,)) * (self._zuko_bound / 5.0)


def _nflows_nsf(dim: int, config: NSFConfig):
    from nflows.transforms.autoregressive import MaskedPiecewiseRationalQuadraticAutoregressiveTransform
    from nflows.transforms.permutations import ReversePermutation

    transforms = []
    for _ in range(config.num_layers):
        transforms.append(
            MaskedPiecewiseRationalQuadraticAutoregressiveTransform(
                features=dim, hidden_features=config.hidden_features, num_bins=config.num_bins,
                tails="linear", tail_bound=config.tail_bound, num_blocks=config.num_blocks,
            )
        )
        transforms.append(ReversePermutation(dim))
    return _nflows_flow(transforms, dim)


__all__ = ["MAF", "NSF", "RealNVP", "gaussian_log_prob"]
