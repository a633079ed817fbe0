"""Name -> density model, with hyperparameters checked against the model's config dataclass; models saved
and loaded by name."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from chronogem.density.autoregressive import MADE, RNADE, MADEConfig, RNADEConfig
from chronogem.density.base import DensityModel
from chronogem.density.flows import MAF, NSF, MAFConfig, NSFConfig, RealNVP, RealNVPConfig
from chronogem.density.gaussian import Gaussian, GaussianConfig, Mixture, MixtureConfig
from chronogem.files import atomic_file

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


def save(model: DensityModel, path: str) -> None:
    """Write the model (name, dim, config, weights, standardisation) to ``path`` atomically."""
    payload = {
        "format": "chronogem.density/1",
        "name": model.name,
        "dim": model.dim,
        "config": dataclasses.asdict(model.config),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    atomic_file(path, lambda f: torch.save(payload, f), mode="wb")


def load(path: str, map_location: str | torch.device = "cpu") -> DensityModel:
    """A model written by ``save``; a missing, corrupt or foreign file is a clear error."""
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:
        raise ValueError(f"{path}: not a readable density-model file ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or payload.get("format") != "chronogem.density/1":
        raise ValueError(f"{path}: not a chronogem density-model file")
    model = make(payload["name"], payload["dim"], **payload["config"])
    model.load_state_dict(payload["state_dict"])
    return model.to(map_location).eval()
