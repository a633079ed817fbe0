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
from chronogem.density.registry import MODELS, NAMES, make

__all__ = [
    "DensityModel", "FitResult", "MODELS", "NAMES", "cross_entropy", "fit", "fit_step", "load",
    "log_prob_batched", "make", "make_optimizer", "save",
]
