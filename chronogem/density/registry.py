"""Name -> density model, with hyperparameters checked against the model's config dataclass."""

from __future__ import annotations

import dataclasses
from typing import Any

from chronogem.density.autoregressive import MADE, RNADE, MADEConfig, RNADEConfig
from chronogem.density.base import DensityModel
from chronogem.density.flows import MAF, NSF, MAFConfig, NSFConfig, RealNVP, RealNVPConfig
from chronogem.density.gaussian import Gaussian, GaussianConfig, Mixture, MixtureConfig

MODELS: dict[str, tuple[type[DensityModel], type]] = {
    "gaussian": (Gaussian, GaussianConfig),
    "mixture": (Mixture, MixtureConfig),
    "rnade": (RNADE, RNADEConfig),
    "made": (MADE, MADEConfig),
    "realnvp": (RealNVP, RealNVPConfig),
    "maf": (MAF, MAFConfig),
    "nsf": (NSF, NSFConfig),
}
NAMES: tuple[str, ...] = tuple(MODELS)


def make(name: str, dim: int, **hparams: Any) -> DensityModel:
    """The density model ``name`` over ``dim`` coordinates; ``hparams`` replace fields of its config
    (defaults: the paper's selected configuration)."""
    if name not in MODELS:
        raise ValueError(f"unknown density model {name!r}; valid names: {', '.join(NAMES)}")
    cls, config_cls = MODELS[name]
    valid = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(hparams) - valid)
    if unknown:
        raise TypeError(f"unknown hyperparameter(s) {unknown} for density model {name!r}; valid: {sorted(valid)}")
    return cls(dim, config_cls(**hparams))
