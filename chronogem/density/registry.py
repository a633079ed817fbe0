"""Name -> density model, with hyperparameters checked against the model's config dataclass; models saved
and loaded by name."""

from __future__ import annotations

import dataclasses
import numbers
import os
from typing import Any

import torch

from chronogem import validate
from chronogem.density.autoregressive import MADE, RNADE, MADEConfig, RNADEConfig
from chronogem.density.base import DensityModel
from chronogem.density.flows import MAF, NSF, MAFConfig, NSFConfig, RealNVP, RealNVPConfig
from chronogem.density.gaussian import Gaussian, GaussianConfig, Mixture, MixtureConfig
from chronogem.density.grid import Grid, GridConfig
from chronogem.files import atomic_file, load_torch

FORMAT = "chronogem.density/1"  # the "format" entry of a saved model

MODELS: dict[str, tuple[type[DensityModel], type]] = {
    "gaussian": (Gaussian, GaussianConfig),
    "mixture": (Mixture, MixtureConfig),
    "rnade": (RNADE, RNADEConfig),
    "made": (MADE, MADEConfig),
    "realnvp": (RealNVP, RealNVPConfig),
    "maf": (MAF, MAFConfig),
    "nsf": (NSF, NSFConfig),
    "grid": (Grid, GridConfig),
}
NAMES: tuple[str, ...] = tuple(MODELS)


def make_config(name: str, **hparams: Any) -> Any:
    """The config of density model ``name`` with ``hparams`` replacing its defaults (the paper's selected
    configuration), checked: an unknown name or hyperparameter, or a value outside its range, is a
    ValueError of one line (an unknown hyperparameter is a TypeError too). Builds no model, so callers
    check their density settings before any work."""
    if name not in MODELS:
        raise ValueError(f"unknown density model {name!r}; valid names: {', '.join(NAMES)}")
    config_cls = MODELS[name][1]
    validate.unknown_fields(f"hyperparameter(s) for density model {name!r}", hparams,
                            (f.name for f in dataclasses.fields(config_cls)))
    config = config_cls(**hparams)
    # fit's defaults, shared by every model's config (checked here for the configs that do not check themselves)
    validate.positive(config, "lr")
    validate.integer_at_least(config, 1, "batch_size")
    return config


def make(name: str, dim: int, **hparams: Any) -> DensityModel:
    """The density model ``name`` over ``dim`` coordinates; ``hparams`` replace fields of its config
    (``make_config``)."""
    if not isinstance(dim, numbers.Integral) or isinstance(dim, bool) or dim < 1:
        raise ValueError(f"density model {name!r}: dim must be an integer >= 1, got {dim!r}")
    config = make_config(name, **hparams)
    return MODELS[name][0](int(dim), config)


def check_fields(config: Any, name_field: str, hparams_field: str, **fixed: Any) -> None:
    """The checks of a config that names a density model and its hyperparameters in two fields (such as
    ``ExplorerConfig.density`` and ``density_hparams``): the name is registered, the hyperparameters are
    (name, value) pairs, and with ``fixed`` (values the config's own fields set, such as lr, which the pairs
    may therefore not hold) they pass the model config's checks. ConfigErrors naming the field; builds
    nothing."""
    cls = type(config).__name__
    validate.require(config, name_field, lambda v: v in MODELS,
                     f"a density model name (unknown density model; valid names: {', '.join(NAMES)})")
    validate.require(config, hparams_field, lambda v: all(isinstance(k, str) for k, _ in v),
                     "a sequence of (name, value) pairs")
    given = {k for k, _ in getattr(config, hparams_field)}
    if given & set(fixed):
        validate.require(config, hparams_field, lambda v: False,
                         f"free of {', '.join(sorted(given & set(fixed)))} ({cls}'s own fields set them)")
    try:
        make_config(getattr(config, name_field), **dict(getattr(config, hparams_field)), **fixed)
    except ValueError as err:
        raise validate.ConfigError(f"{cls}.{hparams_field} = {getattr(config, hparams_field)!r}: {err}") from None


def save(model: DensityModel, path: str) -> None:
    """Write the model (name, dim, config, weights, standardisation) to ``path`` atomically."""
    payload = {
        "format": FORMAT,
        "name": model.name,
        "dim": model.dim,
        "config": dataclasses.asdict(model.config),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    atomic_file(path, lambda f: torch.save(payload, f), mode="wb")


def load(path: str, map_location: str | torch.device = "cpu") -> DensityModel:
    """A model written by ``save``; a missing, corrupt or foreign file is a clear error (``files.load_torch``)."""
    if os.path.isdir(path):
        raise FileNotFoundError(f"no density model at {path} (a folder)")
    payload = load_torch(path, FORMAT, "density model")
    model = make(payload["name"], payload["dim"], **payload["config"])
    model.load_state_dict(payload["state_dict"])
    return model.to(map_location).eval()
