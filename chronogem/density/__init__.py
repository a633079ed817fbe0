"""Torch density models behind one interface (log_prob, sample, fit), selected by name."""

from chronogem.density.base import (
    DensityModel,
    FitResult,
    cross_entropy,
    fit,
    fit_step,
    load,
    log_prob_batched,
    make_optimizer,
    save,
)
from chronogem.density.registry import MODELS, NAMES, check_fields, make, make_config

__all__ = [
    "DensityModel", "FitResult", "MODELS", "NAMES", "check_fields", "cross_entropy", "fit", "fit_step", "load",
    "log_prob_batched", "make", "make_config", "make_optimizer", "save",
]
