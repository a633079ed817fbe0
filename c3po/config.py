"""C3PO's settings: the config dataclass, the fields a resumed run may change, and the SAC config it
implies."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import torch

from chronogem import validate
from chronogem.agents import AUTO, PRECISIONS, UPDATE_MODES, SACConfig


@dataclasses.dataclass(frozen=True)
class C3POConfig:
    """C3PO's settings. The defaults are the paper's (its table "C3PO-SAC Hyperparameters") where it gives
    one; the rest are documented choices."""

    total_env_steps: int = 50_000_000
    """Transitions to collect in all (all envs together; >= 1); a resumed run continues up to this number."""

    num_envs: int = 1024
    """Parallel actors (the paper: 2^10; >= 1)."""

    episode_length: int = 128
    """T: an episode ends on success or after this many steps (the paper: 128; >= 1)."""

    batch_size: int = 1024
    """Transitions per gradient update (the paper: 1024; >= 1)."""

    gamma: float = 0.98
    """Discount (the paper: 0.98), in [0, 1)."""

    lr: float = 3e-5
    """Adam learning rate of the actor, the critics and the temperature (the paper: 3e-5; > 0)."""

    tau: float = 0.005
    """Polyak step of the target critics per update, in (0, 1] (not in the paper; SAC's usual value)."""

    hidden: tuple[int, ...] = (1024, 1024, 1024, 1024)
    """Hidden widths of the actor and of each critic (the paper: 4 x 1024; each >= 1)."""

    normalize_obs: bool = True
    """Standardise observations (and goals) with running statistics (the paper: true)."""

    reward_scale: float = 1.0
    """Multiplier of the stored rewards (the paper: 1; > 0)."""

    init_alpha: float = 1.0
    """Initial SAC temperature (> 0; learned towards an entropy of -action_dim)."""

    learning_starts: int = 2**13
    """Transitions collected with uniform random actions before the first update (the paper's minimum
    replay size, 2^13; >= 0)."""

    buffer_size: int = 2**20
    """Replay capacity in transitions, on the learner's device (the paper: 2^20); at least batch_size and
    num_envs (one vectorised step)."""

    updates_per_step: float = 32.0
    """Gradient updates per vectorised step (>= 0; one transition from each of ``num_envs`` envs). The paper's
    "gradient updates per actor episode: 32 x episode length" read as: while the actors play one episode
    (episode_length vectorised steps, all actors at once) the learner makes 32 x episode_length updates, i.e.
    32 per vectorised step; with 1024 actors and batch 1024 each transition is sampled 32 times on average.
    (Per single actor's episode it would be 32 updates per transition, 32 x 1024 per vectorised step.)"""

    initial_eps: float = 1.0
    """Starting success threshold (> 0) on the squared distance max_i ||b_i - g_i||^2 (tolerant: every body
    within 1 length unit of its goal position, 1 m for the bodies)."""

    eps_threshold: float = 0.9
    """eps is annealed when the running success rate exceeds this (the paper: 0.9), in (0, 1]."""

    eps_multiplier: float = 0.99
    """eps <- eps_multiplier * eps at each anneal (the paper: 0.99), in (0, 1]."""

    success_window: float = 1024.0
    """Running success rate: an exponential moving average with weight 1 / success_window per finished
    episode (``c3po.curriculum``); at least 1."""

    fall_height: float | None = None
    """Torso height below which each step costs ``fall_penalty``; None: the env's default (humanoid 0.8,
    the paper's prior; none for the other envs); inf or nan: no penalty."""

    fall_penalty: float = 10.0
    """Reward subtracted per step with the torso below ``fall_height`` (>= 0): the paper's "high penalty",
    ten times the squared distance of a goal 1 m away, so staying up dominates reaching."""

    observe_velocity: bool = False
    """The policy and the critics also observe the env's generalised velocities (``Env.velocities``; the
    maze has none) beside the body positions; goals and the reward stay on positions, as in the paper
    (whose policy sees positions only: false)."""

    relabel_success: bool = False
    """Recompute each sampled transition's termination (success) at the eps in force when it is learned
    from, not the eps it was collected with (``GoalTask.relabel``); false: as stored (the paper's reading)."""

    tie_goal_norm: bool = False
    """Standardise the goal with the observation's running statistics (one affine map for both, so that a
    pose equal to its goal looks equal to the networks); false: separate statistics per column."""

    num_train_goals: int = 4096
    """Training goals drawn from the goal file (the paper: 4096; >= 1)."""

    num_eval_goals: int = 128
    """Evaluation goals, disjoint from the training goals (the paper: 128; >= 1)."""

    eval_every: int = 1_000_000
    """Evaluate the deterministic policy on every evaluation goal every this many transitions (0: never)."""

    eval_eps: tuple[float, ...] = (1.0, 0.25, 0.1)
    """Fixed thresholds (> 0, at least one) the evaluation reports success at (fixed, unlike the
    curriculum's eps)."""

    log_every: int = 100_000
    """Write a metrics row (CSV, TensorBoard, progress bar) every this many transitions (>= 1)."""

    checkpoint_every: int = 1_000_000
    """Write a checkpoint every this many transitions (0: only at the end and on interrupt)."""

    checkpoint_replay: bool = True
    """Save the replay buffer in checkpoints (needed to resume exactly; up to a few GB at 2^20)."""

    tensorboard: bool = True
    """Also write metrics as TensorBoard events (if TensorBoard is installed)."""

    update_mode: str = AUTO
    """How the SAC updates run (``chronogem.agents.UPDATE_MODES``): auto is cuda-graph on a GPU (an
    iteration's 32 updates, replay sampling included, replayed as one CUDA graph), eager on a CPU and with
    several processes."""

    precision: str = "tf32"
    """Matrix-product arithmetic of the networks on a GPU: fp32, tf32 (TF32 tensor cores) or bf16 (autocast,
    float32 weights). A process-wide torch setting (``chronogem.agents.PRECISIONS``)."""

    seed: int = 0
    """Seed of torch, of the JAX keys and of the train/eval goal split (>= 0)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "total_env_steps", "num_envs", "episode_length", "batch_size",
                                  "num_train_goals", "num_eval_goals", "log_every")
        validate.integer_at_least(self, 0, "learning_starts", "eval_every", "checkpoint_every", "seed")
        validate.in_interval(self, "gamma", 0.0, 1.0, closed_high=False)
        validate.in_interval(self, "tau", 0.0, 1.0, closed_low=False)
        validate.positive(self, "lr", "reward_scale", "init_alpha", "initial_eps")
        validate.at_least(self, 0.0, "updates_per_step", "fall_penalty")
        validate.at_least(self, 1.0, "success_window")
        validate.in_interval(self, "eps_threshold", 0.0, 1.0, closed_low=False)
        validate.in_interval(self, "eps_multiplier", 0.0, 1.0, closed_low=False)
        validate.widths(self, "hidden")
        validate.require(self, "buffer_size", lambda v: isinstance(v, int) and v >= max(self.batch_size, self.num_envs),
                         f"an integer >= batch_size ({self.batch_size}) and >= num_envs ({self.num_envs})")
        validate.require(self, "eval_eps", lambda v: isinstance(v, tuple) and len(v) > 0
                         and all(isinstance(e, (int, float)) and math.isfinite(e) and e > 0 for e in v),
                         "a non-empty tuple of finite numbers > 0")
        validate.require(self, "fall_height", lambda v: v is None or (isinstance(v, (int, float))
                                                                      and not isinstance(v, bool)),
                         "a number (inf or nan: no penalty) or None")
        validate.boolean(self, "normalize_obs", "checkpoint_replay", "tensorboard", "observe_velocity",
                         "relabel_success", "tie_goal_norm")
        validate.one_of(self, "update_mode", (AUTO,) + UPDATE_MODES)
        validate.one_of(self, "precision", PRECISIONS)


# C3PO without a GPU: settings for a small CPU, on top of C3POConfig's defaults (the paper's, for a GPU), chosen
# by measurement on 2 cores (benchmarks/c3po_cpu_speed.py, docs/c3po.md "On a CPU"). The env step of 512 hoppers
# sharded over both cores (chronogem.envs.batch_placement) costs about 130 ms and a SAC update of 2 x 256
# networks on a batch of 256 about 24 ms of one core, near its peak arithmetic rate: at the paper's 32 updates
# per 1024 transitions the updates would take three quarters of the time, so the recipe makes 4 updates per
# step of 512 envs (1 per 128 transitions) with a 10x larger learning rate, about 2.6e3 env steps/s. Evaluation
# and logging come more often, since a CPU run is 10 to 100 times shorter. The policy sees its velocities: on
# hopper at this recipe (1M env steps, 2 seeds) success at eps 0.25 on held-out goals rose from 0.12 to 0.40
# (benchmarks/results/c3po_cpu_ab_velocity/); a GPU run keeps the paper's positions-only observation.
CPU_DEFAULTS: dict[str, Any] = dict(num_envs=512, hidden=(256, 256), batch_size=256, lr=3e-4, updates_per_step=4.0,
                                    eval_every=250_000, log_every=50_000, observe_velocity=True)


def device_config(device: Any, **given: Any) -> C3POConfig:
    """The C3POConfig for learning on ``device`` (a torch device): C3POConfig's defaults (the paper's), then
    ``CPU_DEFAULTS`` where ``device`` is a CPU, then ``given``."""
    cpu = torch.device(device).type == "cpu"
    return C3POConfig(**{**(CPU_DEFAULTS if cpu else {}), **given})


# Fields that may change when a run is resumed; every other field must match the checkpoint's.
RESUMABLE_FIELDS = frozenset({"total_env_steps", "eval_every", "log_every", "checkpoint_every", "checkpoint_replay",
                              "tensorboard", "update_mode", "precision"})


def config_from_dict(values: dict[str, Any]) -> C3POConfig:
    """A C3POConfig from ``dataclasses.asdict`` output (lists back to tuples); unknown keys are an error
    (configs of older layouts are not migrated: their checkpoints are refused by format first)."""
    names = {f.name for f in dataclasses.fields(C3POConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown C3POConfig field(s) {unknown}")
    return C3POConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def sac_config(config: C3POConfig) -> SACConfig:
    """The shared SAC learner's config for a C3PO config."""
    return SACConfig(hidden=config.hidden, lr=config.lr, gamma=config.gamma, tau=config.tau,
                     batch_size=config.batch_size, buffer_size=config.buffer_size, init_alpha=config.init_alpha,
                     normalize_obs=config.normalize_obs, updates_per_step=config.updates_per_step,
                     learning_starts=config.learning_starts, update_mode=config.update_mode,
                     precision=config.precision, seed=config.seed)
