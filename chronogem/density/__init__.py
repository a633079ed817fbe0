"""Torch density models behind one interface (log_prob, sample, fit), selected by name."""

from chronogem.density.base import (
    DensityModel,
    FitResult,
    cross_entropy,
    fit,
    fit_step,
    log_prob_batched,
    make_optimizer,
)
from chronogem.density.registry import MODELS, NAMES, check_fields, load, make, make_config, save

__all__ = [
    "DensityModel", "FitResult", "MODELS", "NAMES", "check_fields", "cross_entropy", "fit", "fit_step", "load",
    "log_prob_batched", "make", "make_config", "make_optimizer", "save",
]
