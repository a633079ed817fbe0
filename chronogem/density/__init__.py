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
from chronogem.density.registry import MODELS, NAMES, load, make, save

__all__ = [
    "DensityModel", "FitResult", "MODELS", "NAMES", "cross_entropy", "fit", "fit_step", "load",
    "log_prob_batched", "make", "make_optimizer", "save",
]
