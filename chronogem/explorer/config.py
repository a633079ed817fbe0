"""ChronoGEM's settings: the config, each env's defaults and prior, and the checks made before a run (how
many density updates a step gets, whether the density is compiled)."""

from __future__ import annotations

import dataclasses
import shutil
import warnings
from typing import Any, Callable, Literal

import jax
import torch

from chronogem import density, envs, validate
from chronogem.density.base import num_minibatches
from chronogem.envs import Env, State

Prior = Callable[[Env, State], jax.Array]  # (env, candidate states) -> (num,) bool, true = allowed


@dataclasses.dataclass(frozen=True)
class ExplorerConfig:
    """ChronoGEM's settings. The defaults are the paper's for the bodies (on a GPU)."""

    num_states: int = 2**17
    """N: states kept after each step (>= 1)."""

    branching: int = 4
    """K: uniform random actions tried from each state per step (>= 1)."""

    horizon: int = 128
    """T: steps (>= 1)."""

    density: str = "nsf"
    """Density model name (chronogem.density.NAMES)."""

    density_on: Literal["obs", "coordinates"] = "obs"
    """What the density is fitted on: the observations (the paper), or ``Env.coordinates`` (the bodies'
    generalised positions, a free or ball joint's orientation as a rotation vector; the maze: its point),
    since the bodies' observations lie on a lower-dimensional manifold, where a density is ill-posed."""

    density_hparams: tuple[tuple[str, object], ...] = (("hidden_features", 512), ("num_layers", 8), ("backend", "zuko"))
    """Hyperparameters of the density model, as (name, value) pairs, checked against its config (lr and
    batch_size are this config's own fields, not hyperparameters here). The default is NSF at the paper's size
    (8 layers of [512, 512]) from zuko, which compiles on a GPU where nflows' NSF does not (docs/performance.md
    has the timings)."""

    lr: float = 3e-5
    """Learning rate of the density model (Adam, the same optimiser throughout the run; > 0)."""

    batch_size: int = 2**11
    """Minibatch size of the density fit (>= 1)."""

    fit_epochs: int = 1
    """Passes over the N*K candidates per step (the paper: 1; >= 1), warm-started from the previous step."""

    resampling: Literal["multinomial", "systematic"] = "systematic"
    """"systematic" (N evenly spaced points on the weights' CDF: about one child per parent under near-flat
    weights, a parent's K children being adjacent; docs/bodies.md compares the two) or "multinomial" (the
    paper: N independent draws, which keep families of siblings)."""

    temperature: float = 1.0
    """Resample with probability proportional to density^-temperature (1: the paper's 1/density); finite
    and > 0."""

    max_log_weight_ratio: float | None = None
    """If set (> 0), log-weights are clipped to at most this far above their median: bounds how much one
    under-estimated region can take over the population. None: the paper's unbounded weights."""

    min_ess_fraction: float | None = 0.75
    """If set (in (0, 1]), adaptive tempering: each step the weights' exponent is lowered from ``temperature`` just
    enough that their effective sample size stays at least this fraction of the allowed candidates (as in
    adaptive SMC samplers): exact 1/density weights of a fitted flow whose tails are off put almost all the
    mass on one candidate, and the population collapses onto it. The default is the rule of those compared
    in docs/bodies.md that spread every body widest. None: the paper's fixed exponent."""

    max_abs_obs: float = 1e3
    """A candidate with any |observation| above this (> 0) is treated as diverged physics."""

    score_chunk: int = 2**16
    """States scored per log_prob call (bounds memory; >= 1)."""

    step_chunk: int | None = None
    """Candidates stepped per physics call (>= 1): the N*K candidates go through the env in sequential chunks
    of this many (``chronogem.envs.step_in_chunks``), which bounds the step's memory. None: all at once.
    Humanoid's defaults step its 2^21 candidates 2^17 at a time (docs/performance.md says why)."""

    compile_density: bool | None = None
    """torch.compile the density fit step and scoring: None on a GPU only, True on a CPU too (where a C++
    compiler is found: inductor needs one; else a warning, and eager), False never. nflows' NSF: on a CPU
    only (docs/performance.md says why)."""

    precision: str = "tf32"
    """The density model's float32 matrix products on a GPU, held by ``run`` (``chronogem.precision``): tf32
    (TF32 tensor cores) or fp32 (torch's default). A CPU: float32."""

    seed: int = 0
    """Seed of the JAX key (reset, actions, resampling offsets) and of torch (model init, minibatches);
    >= 0."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_states", "branching", "horizon", "batch_size", "fit_epochs",
                                  "score_chunk")
        validate.integer_at_least(self, 0, "seed")
        validate.positive(self, "lr", "temperature", "max_abs_obs")
        validate.one_of(self, "resampling", ("multinomial", "systematic"))
        validate.one_of(self, "density_on", ("obs", "coordinates"))
        if self.max_log_weight_ratio is not None:
            validate.positive(self, "max_log_weight_ratio")
        if self.step_chunk is not None:
            validate.integer_at_least(self, 1, "step_chunk")
        if self.min_ess_fraction is not None:
            validate.in_interval(self, "min_ess_fraction", 0.0, 1.0, closed_low=False)
        validate.one_of(self, "precision", ("fp32", "tf32"))
        validate.require(self, "compile_density", lambda v: v is None or isinstance(v, bool), "true, false or none")
        density.check_fields(self, "density", "density_hparams", lr=self.lr, batch_size=self.batch_size)


def compiles_density(config: ExplorerConfig, device: torch.device, model: Any) -> bool:
    """Whether the explorer compiles its density's fit step and scoring (``ExplorerConfig.compile_density``)."""
    if config.compile_density is False or (device.type == "cuda" and getattr(model.config, "backend", "") == "nflows"):
        return False
    if device.type == "cuda" or config.compile_density is None:
        return device.type == "cuda"
    if not (shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")):
        warnings.warn("compile_density: no C++ compiler found for torch.compile on the CPU; the density runs eagerly")
        return False
    return True


def env_defaults(env_name: str) -> dict[str, object]:
    """``env_name``'s ChronoGEM settings over ExplorerConfig's defaults (``envs.spec(env_name).explorer``)."""
    return dict(envs.spec(env_name).explorer)


def env_config(env_name: str, **given: object) -> ExplorerConfig:
    """``env_name``'s ExplorerConfig: the defaults, then the env's (``env_defaults``), then ``given``."""
    return ExplorerConfig(**{**env_defaults(env_name), **given})


def env_prior(env_name: str, min_torso_height: float | None = None) -> Prior | None:
    """The prior of ``env_name``: a torso above ``min_torso_height`` if given (-inf or below -1e9: none),
    else the env's (``envs.spec(env_name).min_torso_height``), else none."""
    height = min_torso_height if min_torso_height is not None else envs.spec(env_name).min_torso_height
    return torso_above(height) if height is not None and height > -1e9 else None


def torso_above(height: float) -> Prior:
    """A prior keeping only states whose torso is above ``height`` (the paper's humanoid uses 0.8)."""

    def prior(env: Env, state: State) -> jax.Array:
        return env.torso_height(state) > height

    return prior


# Below this many minibatch updates per step the flow barely moves from one step to the next. The paper's
# settings give 256 at its N = 2^17 (N*K = 2^19 candidates, minibatch 2048); at N = 2^11 they give 4, with fits
# of about 60 ms a step (benchmarks/results/compare_bodies_gpu_h200_stalled_fits/): a barely trained density.
FEW_FIT_UPDATES = 8


def fit_updates_per_step(config: ExplorerConfig) -> int:
    """Minibatch updates of the density per step: fit_epochs passes over the N*K candidates in minibatches
    of batch_size (chronogem.density.base.num_minibatches). Data-parallel runs split each minibatch across
    processes, so the count is the same."""
    return config.fit_epochs * num_minibatches(config.num_states * config.branching, config.batch_size)


def few_updates_warning(config: ExplorerConfig) -> str | None:
    """A warning when the density gets fewer than FEW_FIT_UPDATES updates a step, else None."""
    updates = fit_updates_per_step(config)
    if updates >= FEW_FIT_UPDATES:
        return None
    return (f"ChronoGEM fits its density with {updates} minibatch update(s) a step (N*K = "
            f"{config.num_states * config.branching} candidates, batch_size {config.batch_size}, fit_epochs "
            f"{config.fit_epochs}, lr {config.lr:g}): the flow will stay barely trained. The defaults are the "
            f"paper's for N = 2^17 (256 updates a step); at this N lower batch_size or raise fit_epochs and lr "
            f"(for example --batch-size 256 --lr 1e-3).")
