"""SAC's settings, and the names of the ways its updates can run."""

from __future__ import annotations

import dataclasses

import torch

from chronogem import validate
from chronogem.precision import PRECISIONS

# How a training loop runs its gradient updates:
#   eager                 plain PyTorch, one kernel launch at a time (the CPU's mode)
#   compile               torch.compile of the update (its default mode)
#   cuda-graph            every update of a loop iteration, replay sampling included, captured in one CUDA graph
#   cuda-graph-compiled   the same with torch.compile's kernels inside the graph
# "auto" picks per device (``resolve_update_mode``).
# (torch.compile's "reduce-overhead" mode was one too: a third of cuda-graph's speed at the paper's sizes on an
# H100, docs/performance.md, with no case where it is the one to choose.)
UPDATE_MODES = ("eager", "compile", "cuda-graph", "cuda-graph-compiled")
GRAPH_MODES = ("cuda-graph", "cuda-graph-compiled")
AUTO = "auto"



@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of SAC and of its training loop. The defaults are the usual ones for MuJoCo."""

    hidden: tuple[int, ...] = (256, 256)
    """Widths of the hidden layers of the actor and of each critic."""

    lr: float = 3e-4
    """Adam learning rate of the actor, the critics and the temperature (> 0)."""

    gamma: float = 0.99
    """Discount factor, in [0, 1)."""

    tau: float = 0.005
    """Polyak step of the target critics, in (0, 1]: target <- (1 - tau) * target + tau * critic, once per
    update."""

    batch_size: int = 256
    """Transitions per gradient update."""

    buffer_size: int = 2**20
    """Capacity of the replay buffer, in transitions (the oldest are overwritten); at least batch_size."""

    init_alpha: float = 1.0
    """Initial entropy temperature alpha (> 0)."""

    target_entropy: float | None = None
    """Entropy the temperature is tuned towards; None: -action_dim."""

    learn_alpha: bool = True
    """Tune alpha by gradient descent towards ``target_entropy``; False keeps it at ``init_alpha``."""

    normalize_obs: bool = True
    """Standardise observations with running statistics (``RunningNorm``) before the networks see them."""

    obs_clip: float = 10.0
    """Standardised observations are clipped to [-obs_clip, obs_clip]."""

    fourier_features: int = 0
    """Random Fourier features of the (standardised) observation as the networks' extra inputs
    (``networks.FourierFeatures``): this many frequencies, a sine and a cosine each; 0: the observation
    alone (the usual SAC)."""

    fourier_scale: float = 1.0
    """Standard deviation of the Fourier features' frequencies, in cycles per standardised unit (> 0)."""

    updates_per_step: float = 1.0
    """Gradient updates per vectorised env step (one step of all ``num_envs`` envs). May be fractional
    (0.25: one update every four steps) or above one; the fraction is carried over between steps."""

    learning_starts: int = 1000
    """Transitions collected (with uniform random actions) before the first update."""

    update_mode: str = AUTO
    """How the updates run (``UPDATE_MODES``): eager, compile (several processes on GPUs), cuda-graph,
    cuda-graph-compiled, or auto: cuda-graph on a GPU, eager on a CPU and with several processes. Modes
    other than eager apply on a GPU only; on a CPU every mode runs eager, since compiling costs more there
    than it saves."""

    autotune: bool = False
    """In the compiled modes (compile, cuda-graph-compiled) on a GPU, inductor's autotuning (``max_autotune``):
    each matrix product's triton templates are timed against cuBLAS and the fastest kept, the bias and ReLU
    fused into it. The same computation, rounded as the chosen kernels round. The first compilation takes
    minutes (inductor caches its choices on the machine). Measured in docs/performance.md."""

    precision: str = "tf32"
    """Matrix-product arithmetic of the updates (``chronogem.precision.PRECISIONS``): fp32, tf32 (TF32
    tensor cores on a GPU; float32 on a CPU) or bf16 (autocast, on a GPU and on a CPU; float32 weights and
    optimiser state). The training loop holds it for its run (``chronogem.precision.matmul_precision``); a
    constructor never sets it."""

    seed: int = 0
    """Seed of torch (initialisation, exploration noise, minibatches) and of the collector's JAX key (>= 0)."""

    def __post_init__(self) -> None:
        validate.widths(self, "hidden")
        # a learning rate of 0 would train nothing
        validate.positive(self, "init_alpha", "obs_clip", "lr", "fourier_scale")
        validate.integer_at_least(self, 0, "fourier_features")
        validate.in_interval(self, "gamma", 0.0, 1.0, closed_high=False)
        validate.in_interval(self, "tau", 0.0, 1.0, closed_low=False)
        validate.integer_at_least(self, 1, "batch_size", "buffer_size")
        validate.integer_at_least(self, 0, "learning_starts")
        validate.at_least(self, 0.0, "updates_per_step")
        validate.require(self, "buffer_size", lambda v: v >= self.batch_size,
                         f"at least batch_size ({self.batch_size})")
        validate.one_of(self, "update_mode", (AUTO,) + UPDATE_MODES)
        validate.one_of(self, "precision", PRECISIONS)
        if self.target_entropy is not None:
            validate.finite(self, "target_entropy")
        validate.boolean(self, "learn_alpha", "normalize_obs", "autotune")
        validate.integer_at_least(self, 0, "seed")


def fourier(config: SACConfig) -> tuple[int, float] | None:
    """The networks' Fourier input (``networks.Fourier``) of ``config``: None without features."""
    return (config.fourier_features, config.fourier_scale) if config.fourier_features else None


def resolve_update_mode(mode: str, device: torch.device, data_parallel: bool = False) -> str:
    """The mode a loop actually runs: eager on a CPU whatever was asked; on a GPU "auto" is cuda-graph for
    one process and eager for several (a captured graph cannot hold the gradient collectives)."""
    if mode not in (AUTO,) + UPDATE_MODES:
        raise ValueError(f"update mode must be one of {(AUTO,) + UPDATE_MODES}, got {mode!r}")
    if device.type != "cuda":
        return "eager"
    if mode == AUTO:
        return "eager" if data_parallel else "cuda-graph"
    if mode in GRAPH_MODES and data_parallel:
        raise ValueError(f"update mode {mode!r} cannot run with several processes (the gradient collectives "
                         f"are not captured); use eager or compile")
    return mode
