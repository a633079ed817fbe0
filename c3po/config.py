"""C3PO's settings: the config dataclass (which nests the SAC learner's), its CPU defaults, the fields a
resumed run may change, and the flat names by which the command line and scripts give settings."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import torch

from chronogem import envs, validate
from chronogem.agents import SACConfig


# The paper's SAC (its table "C3PO-SAC Hyperparameters"): 4 x 1024 networks, batch 1024, lr 3e-5, gamma 0.98,
# a 2^20 replay that must hold 2^13 transitions before the first update. "Gradient updates per actor episode:
# 32 x episode length" is read as: while the actors play one episode (episode_length vectorised steps, all
# actors at once) the learner makes 32 x episode_length updates, i.e. 32 per vectorised step; with 1024 actors
# and batch 1024 each transition is sampled 32 times on average. (Per single actor's episode it would be 32
# updates per transition, 32 x 1024 per vectorised step.) tau, init_alpha and the tuned temperature are not in
# the paper: SAC's usual values.
# What the reward is minus (C3POConfig.reward_distance); the path lengths need walls (the maze).
REWARD_DISTANCES = ("squared", "path", "path_squared")

PAPER_SAC = SACConfig(hidden=(1024, 1024, 1024, 1024), lr=3e-5, gamma=0.98, tau=0.005, batch_size=1024,
                      buffer_size=2**20, init_alpha=1.0, normalize_obs=True, updates_per_step=32.0,
                      learning_starts=2**13)


@dataclasses.dataclass(frozen=True)
class C3POConfig:
    """C3PO's settings. The defaults are the paper's (its table "C3PO-SAC Hyperparameters") where it gives
    one; the rest are documented choices. The SAC learner's settings are one nested ``SACConfig``; scripts
    and the command line give all settings by flat name (``c3po_config``, ``with_settings``)."""

    sac: SACConfig = PAPER_SAC
    """The SAC learner's settings (``chronogem.agents.SACConfig``): the paper's ``PAPER_SAC`` by default.
    ``sac.seed`` is the run's seed: torch's, the JAX keys' and the train/eval goal split's. Its
    ``buffer_size`` is at least ``num_envs`` (one vectorised step)."""

    total_env_steps: int = 50_000_000
    """Transitions to collect in all (all envs together; >= 1); a resumed run continues up to this number."""

    num_envs: int = 1024
    """Parallel actors (the paper: 2^10; >= 1)."""

    episode_length: int = 128
    """T: an episode ends on success or after this many steps (the paper: 128; >= 1)."""

    reward_scale: float = 1.0
    """Multiplier of the stored rewards (the paper: 1; > 0)."""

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

    reward_distance: str = "squared"
    """What the reward is minus (``REWARD_DISTANCES``): "squared", max_i ||b_i - g_i||^2 (the paper's);
    on the maze only, "path", the length of the shortest path around the walls (``c3po.geodesic``), or
    "path_squared", its square, so that the reward of a goal behind a wall grows along the way through the
    corridors. Success and the evaluation stay on the straight-line squared distance."""

    start_from_goals: float = 0.0
    """Share of training episodes (in [0, 1]) that start from the state of a training goal drawn uniformly
    (its full physics, from the goal file) instead of the env's reset; 0: the paper's, every episode from the
    reset. The evaluation always starts from the reset. A start behind a wall lets the policy learn the far
    rooms and their corridors from both sides before it can get there from the start."""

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

    def __post_init__(self) -> None:
        validate.require(self, "sac", lambda v: isinstance(v, SACConfig), "a chronogem.agents.SACConfig")
        validate.integer_at_least(self, 1, "total_env_steps", "num_envs", "episode_length", "num_train_goals",
                                  "num_eval_goals", "log_every")
        validate.integer_at_least(self, 0, "eval_every", "checkpoint_every")
        validate.positive(self, "reward_scale", "initial_eps")
        validate.at_least(self, 0.0, "fall_penalty")
        validate.at_least(self, 1.0, "success_window")
        validate.in_interval(self, "eps_threshold", 0.0, 1.0, closed_low=False)
        validate.in_interval(self, "eps_multiplier", 0.0, 1.0, closed_low=False)
        if self.sac.buffer_size < self.num_envs:
            raise validate.ConfigError(f"C3POConfig: sac.buffer_size must be >= num_envs ({self.num_envs}), got "
                             f"{self.sac.buffer_size}")
        validate.require(self, "eval_eps", lambda v: isinstance(v, tuple) and len(v) > 0
                         and all(isinstance(e, (int, float)) and math.isfinite(e) and e > 0 for e in v),
                         "a non-empty tuple of finite numbers > 0")
        validate.require(self, "fall_height", lambda v: v is None or (isinstance(v, (int, float))
                                                                      and not isinstance(v, bool)),
                         "a number (inf or nan: no penalty) or None")
        validate.boolean(self, "checkpoint_replay", "tensorboard", "observe_velocity", "relabel_success",
                         "tie_goal_norm")
        validate.one_of(self, "reward_distance", REWARD_DISTANCES)
        validate.in_interval(self, "start_from_goals", 0.0, 1.0)


# C3PO without a GPU: settings for a small CPU, on top of C3POConfig's defaults (the paper's, for a GPU), chosen
# by measurement on 2 cores (benchmarks/c3po_cpu_speed.py, docs/c3po.md "On a CPU"). The env step of 512 hoppers
# sharded over both cores (chronogem.envs.batch_placement) costs 60 to 80 ms (with XLA's CPU fusion emitters
# off, as `import chronogem` sets them) and a SAC update of 2 x 256 networks on a batch of 256 15 to 24 ms of
# one core, near its peak arithmetic rate: at the paper's 32 updates per 1024 transitions the updates would
# take most of the time, so the recipe makes 4 updates per step of 512 envs (1 per 128 transitions) with a
# 10x larger learning rate, about 4e3 env steps/s. Evaluation and logging come more often, since a CPU run is
# 10 to 100 times shorter. The policy sees its velocities: on
# hopper at this recipe (1M env steps, 2 seeds) success at eps 0.25 on held-out goals rose from 0.12 to 0.40
# (benchmarks/results/c3po_cpu_ab_velocity/); a GPU run keeps the paper's positions-only observation.
CPU_DEFAULTS: dict[str, Any] = dict(num_envs=512, hidden=(256, 256), batch_size=256, lr=3e-4, updates_per_step=4.0,
                                    eval_every=250_000, log_every=50_000, observe_velocity=True)


SAC_FIELDS = frozenset(f.name for f in dataclasses.fields(SACConfig))
"""Settings given by flat name that belong to the nested ``C3POConfig.sac``."""

C3PO_FIELDS = frozenset(f.name for f in dataclasses.fields(C3POConfig)) - {"sac"}
"""C3POConfig's own settings."""


def with_settings(config: C3POConfig, **settings: Any) -> C3POConfig:
    """``config`` with ``settings`` replaced, each given by its flat name (a C3POConfig field, or a SACConfig
    field of ``config.sac``); an unknown name is an error that lists the known ones."""
    unknown = sorted(set(settings) - SAC_FIELDS - C3PO_FIELDS)
    if unknown:
        raise ValueError(f"unknown C3PO setting(s) {unknown}; known: {sorted(SAC_FIELDS | C3PO_FIELDS)}")
    sac = {k: v for k, v in settings.items() if k in SAC_FIELDS}
    own = {k: v for k, v in settings.items() if k in C3PO_FIELDS}
    return dataclasses.replace(config, sac=dataclasses.replace(config.sac, **sac), **own)


def c3po_config(**settings: Any) -> C3POConfig:
    """A C3POConfig from flat names: the paper's defaults, then ``settings`` (``with_settings``)."""
    return with_settings(C3POConfig(), **settings)


def flat_settings(config: C3POConfig) -> dict[str, Any]:
    """Every setting of ``config`` by flat name, the nested SAC config's included: {name: value}."""
    own = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.name != "sac"}
    return {**dataclasses.asdict(config.sac), **own}


def device_config(device: Any, env_name: str | None = None, **given: Any) -> C3POConfig:
    """The C3POConfig for learning on ``device`` (a torch device): C3POConfig's defaults (the paper's), then
    ``CPU_DEFAULTS`` where ``device`` is a CPU, then the settings of ``env_name`` if given
    (``chronogem.envs.spec(env_name).c3po``: the maze's units), then ``given`` (flat names)."""
    cpu = torch.device(device).type == "cpu"
    env = dict(envs.spec(env_name).c3po) if env_name is not None else {}
    return c3po_config(**{**(CPU_DEFAULTS if cpu else {}), **env, **given})


# Fields (flat names) that may change when a run is resumed; every other setting must match the checkpoint's.
RESUMABLE_FIELDS = frozenset({"total_env_steps", "eval_every", "log_every", "checkpoint_every", "checkpoint_replay",
                              "tensorboard", "update_mode", "precision", "autotune"})


def config_from_dict(values: dict[str, Any]) -> C3POConfig:
    """A C3POConfig from ``dataclasses.asdict`` output (the SAC config nested under "sac"; lists back to
    tuples); unknown keys are an error (configs of older layouts are not migrated: their checkpoints are
    refused by format first)."""
    tuples = lambda d: {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}  # noqa: E731
    unknown = sorted(set(values) - C3PO_FIELDS - {"sac"})
    if unknown or not isinstance(values.get("sac"), dict):
        raise ValueError(f"not a C3POConfig of this layout: unknown field(s) {unknown}" if unknown
                         else "not a C3POConfig of this layout: no nested 'sac' settings")
    unknown_sac = sorted(set(values["sac"]) - SAC_FIELDS)
    if unknown_sac:
        raise ValueError(f"unknown SACConfig field(s) {unknown_sac}")
    own = {k: v for k, v in values.items() if k != "sac"}
    return C3POConfig(sac=SACConfig(**tuples(values["sac"])), **tuples(own))
