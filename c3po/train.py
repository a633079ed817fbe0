"""C3PO training (Algorithm 2): goal-conditioned SAC on a goal dataset with the success-threshold curriculum.

One iteration (``Trainer.step``) collects one transition from each of ``num_envs`` parallel envs pursuing
goals drawn from the training goals, folds the episodes that finished into the curriculum (which may anneal
eps), stores the transitions, and runs ``updates_per_step`` SAC updates on average. Finished or diverged envs
restart with a fresh goal inside the collector's jitted reset; a diverged transition is never stored and is
counted. Nothing in an iteration reads a value back to the host: the loop reads the device only when it
logs, evaluates or checkpoints.

Files in the output folder: ``checkpoint.pt`` (everything needed to resume exactly: networks, optimisers,
normaliser, curriculum, replay buffer, collector state, RNG states and keys, counters, history),
``policy.pt`` (what ``c3po.load_policy`` needs, small), ``metrics.csv``, ``training.png`` (its success rate
and eps against env steps, at the end), ``config.json``, and TensorBoard
event files under ``tensorboard/`` when TensorBoard is installed. Checkpoints are written through a
temporary file and a rename, at intervals, at the end and on Ctrl-C (at the next step boundary, so the
saved state is always consistent; a second Ctrl-C stops at once without saving).

Several processes (``torchrun``, ``dist=chronogem.distributed.init()``): ``num_envs``, ``batch_size`` and
``buffer_size`` stay global and are split evenly, so a run means the same on any number of processes W.
Each process runs num_envs/W actors and keeps their transitions in its own replay (buffer_size/W); every
update takes batch_size/W transitions on each process and averages the gradients over processes, so
the networks, optimisers and normaliser (merged from every process's observations) stay identical
everywhere. The curriculum folds in the finished episodes of all processes, so eps is global. Ctrl-C is
agreed on with a host-side flag at every step (no GPU wait), and checkpoints gather every process's
actors, replay and RNG states into one file that rank 0 writes; it resumes on any W: exactly on the same
W, and on another with the same networks, optimisers, curriculum, counters, envs and stored
transitions (re-dealt among the processes, oldest first) but new random streams. Rank 0 alone writes
files and shows the progress bar; every process reads the run folder, so several hosts need a shared file
system. Caveats: each process samples its own replay, so a global minibatch is stratified by process (the
same as uniform while the processes keep equal shares, which they do unless physics diverges unevenly);
every process runs the whole evaluation (identical results); torchrun kills its workers 30 s after
SIGTERM, which may not be enough to gather and write a large replay (``checkpoint_replay``), in which case
the previous checkpoint stays.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import os
import signal
import threading
import time
from typing import Any, Callable, Iterator

import jax
import numpy as np
import torch
from torch import Tensor

from c3po.curriculum import Curriculum
from c3po.evaluate import evaluate_success, make_evaluator
from c3po.goals import GoalTask, default_fall_height
from c3po.policy import POLICY_FILE, POLICY_FORMAT
from chronogem import envs
from chronogem import bridge, validate
from chronogem.agents import AUTO, PRECISIONS, SAC, UPDATE_MODES, Collector, Loop, ReplayBuffer, SACConfig
from chronogem.dataset import GoalSet, load_goals, split
from chronogem.distributed import Dist, broadcast_module_
from chronogem.files import atomic_file, tuplify, write_json

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.csv"
CHECKPOINT_FORMAT = "c3po.checkpoint/2"
READABLE_FORMATS = ("c3po.checkpoint/1", CHECKPOINT_FORMAT)  # /1: one process (buffer, key, RNG not lists)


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
        validate.boolean(self, "normalize_obs", "checkpoint_replay", "tensorboard")
        validate.one_of(self, "update_mode", (AUTO,) + UPDATE_MODES)
        validate.one_of(self, "precision", PRECISIONS)


# Fields that may change when a run is resumed; every other field must match the checkpoint's.
RESUMABLE_FIELDS = frozenset({"total_env_steps", "eval_every", "log_every", "checkpoint_every", "checkpoint_replay",
                              "tensorboard", "update_mode", "precision"})


def _migrate(values: dict[str, Any]) -> dict[str, Any]:
    """Config dicts saved with the older fields compile, compile_mode and tf32 (all resumable), in the
    current ones."""
    values = dict(values)
    compile_on, mode, tf32 = values.pop("compile", None), values.pop("compile_mode", None), values.pop("tf32", None)
    if mode is not None and "update_mode" not in values:
        values["update_mode"] = "eager" if compile_on is False else {"default": "compile"}.get(mode, mode)
    if tf32 is not None and "precision" not in values:
        values["precision"] = "tf32" if tf32 else "fp32"
    return values


def config_from_dict(values: dict[str, Any]) -> C3POConfig:
    """A C3POConfig from ``dataclasses.asdict`` output (lists back to tuples); unknown keys are an error."""
    values = _migrate(values)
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


def load_checkpoint(path: str) -> dict[str, Any]:
    """A checkpoint written by ``Trainer``; a missing, corrupt or foreign file is a clear error."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path}: nothing to resume")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds (pickle, zip, EOF, runtime) for a damaged file
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(ckpt, dict) or ckpt.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{path}: not a C3PO checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    required = {"env", "env_overrides", "config", "train_goals", "sac", "curriculum", "collector", "rng", "counters",
                "history", "buffer"}
    missing = sorted(required - set(ckpt))
    if missing:
        raise ValueError(f"{path}: corrupt C3PO checkpoint, missing {missing}")
    return ckpt


def read_checkpoint_config(out: str) -> C3POConfig:
    """The config of the run whose checkpoint is in folder ``out``."""
    return config_from_dict(load_checkpoint(os.path.join(out, CHECKPOINT))["config"])


def goal_split(env: str, goals: str | GoalSet, config: C3POConfig,
               env_overrides: dict[str, Any] | None = None) -> tuple[GoalSet, GoalSet, dict[str, Any]]:
    """Training goals, evaluation goals and the env overrides to build ``env`` with, from a goal file or
    set; a missing file, a file for another env, overrides that contradict the goal set's or too few goals
    for the split are clear errors (nothing is built here)."""
    if env not in envs.NAMES:
        raise ValueError(f"unknown env {env!r}; valid names: {', '.join(envs.NAMES)}")
    goal_set = load_goals(goals, env=env) if isinstance(goals, str) else goals
    if goal_set.env != env:
        raise ValueError(f"the goal set is for env {goal_set.env!r}, not {env!r}")
    saved = tuplify(dict(goal_set.meta.get("env_overrides") or {}))
    if env_overrides is not None and tuplify(dict(env_overrides)) != saved:  # a set made without any too
        raise ValueError(f"env overrides {env_overrides} differ from the goal set's {saved or '(none)'}")
    overrides = tuplify(dict(env_overrides)) if env_overrides is not None else saved
    train_goals, eval_goals = split(goal_set, config.num_train_goals, config.num_eval_goals, seed=config.seed)
    return train_goals, eval_goals, overrides


@contextlib.contextmanager
def _deferred_interrupt() -> Iterator[Callable[[], bool]]:
    """Turn the first Ctrl-C (or SIGTERM: what torchrun and batch schedulers send) into a flag the loop
    checks between steps (so the checkpoint it then writes is of a consistent state); a second one raises
    KeyboardInterrupt at once. Outside the main thread signals cannot be caught, and the flag stays false."""
    flag = [False]
    if threading.current_thread() is not threading.main_thread():
        yield lambda: flag[0]
        return

    def handler(signum: int, frame: Any) -> None:
        if flag[0]:
            raise KeyboardInterrupt
        flag[0] = True

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: flag[0]
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


LOSSES = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q", "entropy")


def metric_columns(config: C3POConfig) -> list[str]:
    """The metrics file's columns (fixed, so rows appended after a resume line up)."""
    return (["env_steps", "updates", "episodes", "success_rate", "success_rate_running", "eps", "anneals",
             "episode_return", "episode_length", "diverged", *LOSSES, "env_steps_per_s", "updates_per_s", "time_s"]
            + [f"eval_success@{e:g}" for e in config.eval_eps] + ["eval_min_distance", "eval_final_distance"])


class Trainer:
    """A C3PO run in the folder ``out`` (see the module docstring).

    ``goals`` is a goal-dataset path (``chronogem.dataset``) or a loaded GoalSet; it must be for ``env``.
    The env is built with the overrides the goal set was made with, unless ``env_overrides`` is given
    (then the two must agree). The goal file, the split and (with ``resume``) the checkpoint are checked
    before anything is built or compiled. Without ``resume`` the folder must not hold a checkpoint yet;
    with it, the run continues from ``out/checkpoint.pt`` and ``config`` may differ from the saved one only
    in ``RESUMABLE_FIELDS``. ``device`` is where torch learns (default: the GPU when JAX simulates on one).
    """

    def __init__(self, env: str, goals: str | GoalSet, out: str, config: C3POConfig = C3POConfig(), *,
                 env_overrides: dict[str, Any] | None = None, resume: bool = False,
                 device: torch.device | str | None = None, dist: Dist | None = None):
        train_goals, eval_goals, overrides = goal_split(env, goals, config, env_overrides)
        self.dist = dist
        self.world = dist.world if dist is not None else 1
        self.rank = dist.rank if dist is not None else 0
        self.is_main = self.rank == 0
        self._reduce = dist.sum if dist is not None else None
        local_envs, local_batch, local_buffer = (self._share(config, name)
                                                 for name in ("num_envs", "batch_size", "buffer_size"))
        self.local_batch = local_batch
        self.out = out
        self.env_name = env
        self.env_overrides = overrides
        self.checkpoint_path = os.path.join(out, CHECKPOINT)
        saved, error = None, None
        try:  # every process reads the folder (several hosts need a shared file system)
            if resume:
                saved = load_checkpoint(self.checkpoint_path)
                self._check_resumable(saved, config, overrides, train_goals.obs)
            elif os.path.exists(self.checkpoint_path):
                raise FileExistsError(f"{out} already holds a C3PO run ({CHECKPOINT}); resume it or use another folder")
        except (FileNotFoundError, FileExistsError, ValueError) as err:
            error = err
        # The processes agree before the first collective, so an error on one stops all instead of a hang.
        if dist is not None and dist.any(error is not None) and error is None:
            raise RuntimeError(f"another process could not start the run in {out} (see its error)")
        if error is not None:
            raise error
        self.config = config
        self.train_goals = train_goals.obs.to(torch.float32).cpu()  # (num_train_goals, obs_dim)
        self.eval_goals = eval_goals.obs.to(torch.float32).cpu()  # (num_eval_goals, obs_dim)

        self.device = bridge.learner_device(device)
        torch.manual_seed(config.seed)  # the same on every process: identical networks from the start
        generator = torch.Generator(device=self.device).manual_seed(self._stream_seed(config.seed))
        self.env = envs.make(env, **overrides)
        self.fall_height = default_fall_height(env, config.fall_height)
        self.curriculum = Curriculum(config.initial_eps, config.eps_threshold, config.eps_multiplier,
                                     config.success_window, self.device)
        self.task = GoalTask(self.env, self.train_goals.numpy(), self.curriculum.eps, self.fall_height,
                             config.fall_penalty)
        self.sac = SAC(self.task.obs_dim, self.task.action_dim, self.task.action_low, self.task.action_high,
                       sac_config(config), self.device, grad_mean=dist.mean if dist is not None else None)
        if dist is not None:  # identical already (same seed); made certain, since every step assumes it
            broadcast_module_(self.sac.modules(), dist)
            # From here on each process draws its own actions and policy noise.
            torch.manual_seed(self._stream_seed(config.seed, salt=-1))
        buffer = ReplayBuffer(local_buffer, self.task.obs_dim, self.task.action_dim, self.device)
        key_collect, self._key_eval = jax.random.split(jax.random.key(config.seed))
        if dist is not None:  # each process's actors start from their own states
            key_collect = jax.random.fold_in(key_collect, self.rank)
        collector = Collector(self.task, local_envs, config.episode_length, key_collect, self.device)
        self.loop = Loop(self.sac, buffer, collector, local_batch, generator, world=self.world, reduce=self._reduce,
                         reward_scale=config.reward_scale)
        self.buffer, self.collector, self.generator = buffer, collector, generator
        self._evaluator: Collector | None = None
        self._eval_result: dict[str, Tensor] | None = None

        self.next_log = config.log_every
        self.next_eval = config.eval_every
        self.next_checkpoint = config.checkpoint_every
        self.elapsed_before = 0.0  # wall seconds of the run before this process (resumed runs)
        self.history: list[dict[str, float]] = []
        self.interrupted = False
        if saved is not None:
            self._restore(saved)
        self._last_mark = (self.env_steps, self.updates, time.perf_counter())
        self._start = time.perf_counter()
        os.makedirs(out, exist_ok=True)
        self._writer = None
        if self.is_main:
            self._prepare_metrics_files(resumed=saved is not None)

    # -- construction helpers -----------------------------------------------------------------------------

    def _share(self, config: C3POConfig, name: str) -> int:
        """This process's share of a global size; an error unless the number of processes divides it."""
        value = getattr(config, name)
        if value % self.world:
            raise ValueError(f"C3POConfig.{name}={value} must be divisible by the number of processes ({self.world})")
        return value // self.world

    def _stream_seed(self, seed: int, salt: int = 0) -> int:
        """The seed of this process's replay-sampling stream: the config's on one process (unchanged from
        a single-process run), distinct per process otherwise (``salt`` starts new streams on resume)."""
        return seed if self.world == 1 and salt == 0 else int(hash((seed, self.rank, self.world, salt)) % 2**62)

    # The loop's counters, read and restored through the trainer.
    env_steps = property(lambda self: self.loop.env_steps, lambda self, v: setattr(self.loop, "env_steps", v))
    updates = property(lambda self: self.loop.updates, lambda self, v: setattr(self.loop, "updates", v))
    update_budget = property(lambda self: self.loop.update_budget,
                             lambda self, v: setattr(self.loop, "update_budget", v))

    def _check_resumable(self, saved: dict[str, Any], config: C3POConfig, overrides: dict[str, Any],
                         train_goals: Tensor) -> None:
        path = self.checkpoint_path
        if saved["env"] != self.env_name:
            raise ValueError(f"{path} is a run on env {saved['env']!r}, not {self.env_name!r}")
        if tuplify(saved["env_overrides"]) != overrides:
            raise ValueError(f"{path} was trained with env overrides {saved['env_overrides']}, not {overrides}")
        old = config_from_dict(saved["config"])
        changed = [f.name for f in dataclasses.fields(C3POConfig)
                   if f.name not in RESUMABLE_FIELDS and getattr(old, f.name) != getattr(config, f.name)]
        if changed:
            detail = ", ".join(f"{n}: {getattr(old, n)!r} -> {getattr(config, n)!r}" for n in changed)
            raise ValueError(f"cannot resume {path} with a different config ({detail}); only "
                             f"{sorted(RESUMABLE_FIELDS)} may change")
        if not torch.equal(saved["train_goals"], train_goals.to(torch.float32).cpu()):
            raise ValueError(f"{path} was trained on other goals than this goal file's training split")

    def _prepare_metrics_files(self, resumed: bool) -> None:
        self.columns = metric_columns(self.config)
        path = os.path.join(self.out, METRICS)
        # Rows logged after the checkpoint (a crash) are dropped, so the file continues from the checkpoint.
        rows = []
        if resumed and os.path.exists(path):
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if float(r.get("env_steps") or math.inf) <= self.env_steps]
        atomic_file(path, lambda f: self._write_rows(f, rows))
        write_json(os.path.join(self.out, "config.json"), {"env": self.env_name, "env_overrides": self.env_overrides,
                                                          "config": dataclasses.asdict(self.config)}, default=str)
        self._writer = None
        if self.config.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # TensorBoard is optional: the CSV holds the same numbers
                SummaryWriter = None
            if SummaryWriter is not None:
                # purge_step drops events a crashed run wrote past the checkpoint.
                self._writer = SummaryWriter(os.path.join(self.out, "tensorboard"),
                                             purge_step=self.env_steps if resumed else None)

    def _write_rows(self, f: Any, rows: list[dict[str, Any]]) -> None:
        w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)

    # -- the loop -----------------------------------------------------------------------------------------

    def policy(self, obs: Tensor) -> Tensor:
        """The stochastic training policy on policy observations (num, 2 * obs_dim)."""
        return self.sac.act(obs)

    def step(self) -> dict[str, Tensor]:
        """One iteration: ``Loop.step`` (a transition from every env, the replay, the updates), then the
        curriculum folds in the episodes that finished. Returns the collected batch. No host
        synchronisation."""
        batch = self.loop.step()
        # Success is the only termination, so a finished episode succeeded iff it terminated.
        self.curriculum.update(batch["terminated"], batch["episode_done"], reduce=self._reduce)
        return batch

    def run(self, progress: bool = True,
            callback: Callable[[dict[str, float], "Trainer"], bool | None] | None = None) -> list[dict[str, float]]:
        """Train up to ``config.total_env_steps``, logging, evaluating and checkpointing at their intervals,
        and checkpoint at the end. ``callback`` gets every metrics record; returning True stops the run
        (checkpointed). Ctrl-C stops it too, checkpointed, with ``interrupted`` set. Returns the history."""
        from tqdm import tqdm

        cfg = self.config
        bar = tqdm(total=cfg.total_env_steps, initial=min(self.env_steps, cfg.total_env_steps), desc="C3PO",
                   unit="step", disable=not (progress and self.is_main), dynamic_ncols=True)
        logged_at = self.env_steps
        try:
            with _deferred_interrupt() as interrupted:
                while self.env_steps < cfg.total_env_steps:
                    self.step()
                    bar.update(cfg.num_envs)
                    finished = self.env_steps >= cfg.total_env_steps
                    if cfg.eval_every and self.env_steps >= self.next_eval:
                        self.next_eval += cfg.eval_every
                        self._eval_result = self.evaluate(self._eval_key())
                    stop = False
                    if self.env_steps >= self.next_log or finished:
                        self.next_log += cfg.log_every
                        record = self.log()
                        logged_at = self.env_steps
                        bar.set_postfix(success=f"{record['success_rate_running']:.2f}", eps=f"{record['eps']:.3g}",
                                        ret=f"{record['episode_return']:.3g}")
                        stop = bool(callback is not None and callback(record, self))
                        if self.dist is not None:  # every process stops at the same step, or none does
                            stop = self.dist.any(stop)
                    if cfg.checkpoint_every and self.env_steps >= self.next_checkpoint and not finished:
                        self.next_checkpoint += cfg.checkpoint_every
                        self.save_checkpoint()
                    # A Ctrl-C may reach the processes at different steps: they agree on it each step.
                    if interrupted() if self.dist is None else self.dist.any(interrupted()):
                        self.interrupted = True
                    if stop or self.interrupted:
                        break
                if logged_at != self.env_steps:
                    self.log()
                self.save_checkpoint()
                self._plot_curves()
        finally:
            bar.close()
            if self._writer is not None:
                self._writer.flush()
        return self.history

    def _plot_curves(self) -> None:
        """``training.png`` beside ``metrics.csv`` (rank 0): success rate and eps against env steps."""
        if not self.is_main or not os.path.isfile(os.path.join(self.out, METRICS)):
            return
        from c3po.evaluate import plot_training_curves  # (c3po.evaluate imports nothing from here)

        plot_training_curves(os.path.join(self.out, "training.png"), {self.env_name: self.out},
                             f"C3PO on {self.env_name}, {self.env_steps} env steps")

    # -- evaluation, metrics ------------------------------------------------------------------------------

    def _eval_key(self) -> jax.Array:
        return jax.random.fold_in(self._key_eval, self.env_steps // max(self.config.num_envs, 1))

    def evaluate(self, key: jax.Array, eps: tuple[float, ...] | None = None,
                 policy: Callable[[Tensor], Tensor] | None = None) -> dict[str, Tensor]:
        """``policy`` (default: the learner's deterministic policy) towards every evaluation goal
        (``c3po.evaluate_success``), at the config's ``eval_eps`` or the given thresholds. The evaluation collector
        is built (compiled) on first use, then reused."""
        if self._evaluator is None:
            self._evaluator = make_evaluator(self.env, self.eval_goals, self.config.episode_length,
                                             jax.random.key(0), self.device)
        thresholds = torch.tensor(eps if eps is not None else self.config.eval_eps, dtype=torch.float32)
        if policy is None:
            policy = lambda o: self.sac.act(o, deterministic=True)  # noqa: E731
        return evaluate_success(self._evaluator, policy, key, thresholds)

    def log(self) -> dict[str, float]:
        """Read the statistics back (the one host synchronisation of a log interval), append a record to
        the history, the CSV and TensorBoard, and return it."""
        cur = self.curriculum
        # Episode sums and the divergence count are per process: summed (rate, eps, anneals are global).
        counts = torch.cat([self.loop.episodes.take(), self.collector.diverged.double()[None]])
        if self._reduce is not None:
            counts = self._reduce(counts)
        parts = [counts[:4], torch.stack([cur.rate.double(), cur.eps.double(), cur.anneals.double(), counts[4]])]
        losses = (torch.stack([self.loop.losses[n].double() for n in LOSSES]) if self.loop.losses else
                  torch.full((len(LOSSES),), math.nan, dtype=torch.float64, device=self.device))
        if self.dist is not None:  # each process's last minibatch: their mean is the global batch's
            losses = self.dist.mean(losses)
        parts.append(losses)
        if self._eval_result is not None:
            ev = self._eval_result
            parts += [ev["success"].double(), torch.stack([ev["min_distance"], ev["final_distance"]]).double()]
        values = torch.cat([p.to(self.device) for p in parts]).tolist()
        (sum_return, sum_length, count, wins), (rate, eps, anneals, diverged) = values[:4], values[4:8]
        now = time.perf_counter()
        steps0, updates0, t0 = self._last_mark
        dt = max(now - t0, 1e-9)
        record: dict[str, float] = {
            "env_steps": self.env_steps, "updates": self.updates, "episodes": int(count),
            "success_rate": wins / count if count else math.nan, "success_rate_running": rate, "eps": eps,
            "anneals": int(anneals), "episode_return": sum_return / count if count else math.nan,
            "episode_length": sum_length / count if count else math.nan, "diverged": int(diverged),
        }
        record.update(zip(LOSSES, values[8:8 + len(LOSSES)]))
        record["env_steps_per_s"] = (self.env_steps - steps0) / dt
        record["updates_per_s"] = (self.updates - updates0) / dt
        record["time_s"] = self.elapsed_before + now - self._start
        rest = values[8 + len(LOSSES):]
        if self._eval_result is not None:
            k = len(self.config.eval_eps)
            record.update({f"eval_success@{e:g}": v for e, v in zip(self.config.eval_eps, rest[:k])})
            record["eval_min_distance"], record["eval_final_distance"] = rest[k:k + 2]
            self._eval_result = None
        self._last_mark = (self.env_steps, self.updates, now)
        self.history.append(record)
        if not self.is_main:
            return record
        with open(os.path.join(self.out, METRICS), "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(record)
        if self._writer is not None:
            for name, value in record.items():
                if name != "env_steps" and isinstance(value, (int, float)) and math.isfinite(value):
                    self._writer.add_scalar(f"c3po/{name}", value, self.env_steps)
        return record

    # -- checkpoints --------------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any] | None:
        """Everything ``resume`` needs (reads the device back: checkpoint time only). With several
        processes every one must call it (it gathers their actors, replay and RNG states); rank 0 gets the
        whole run, the others None."""
        rng: dict[str, Any] = {"torch": torch.get_rng_state(), "generator": self.generator.get_state()}
        if self.device.type == "cuda":
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        buffer = self.buffer.state_dict() if self.config.checkpoint_replay else None
        collector = self.collector.state_dict()
        sums = self.loop.episodes.sums.clone()
        if self.dist is not None:
            rng = {k: self.dist.gather_host(v) for k, v in rng.items()}  # per process, in rank order
            buffer = _gather_buffer(buffer, self.dist) if buffer is not None else None
            collector = _gather_collector(collector, self.dist)
            sums = self.dist.sum(sums)
        else:
            buffer = [buffer] if buffer is not None else None
            rng = {k: [v] for k, v in rng.items()}
            collector = {**collector, "key": [collector["key"]]}
        if not self.is_main:
            return None
        return {
            "format": CHECKPOINT_FORMAT, "env": self.env_name, "env_overrides": self.env_overrides,
            "config": dataclasses.asdict(self.config), "train_goals": self.train_goals.clone(), "world": self.world,
            "sac": self.sac.state_dict(), "curriculum": self.curriculum.state_dict(),
            "buffer": buffer, "collector": collector, "rng": rng,
            "episode_sums": sums.cpu(),
            "counters": {"env_steps": self.env_steps, "updates": self.updates, "update_budget": self.update_budget,
                         "next_log": self.next_log, "next_eval": self.next_eval,
                         "next_checkpoint": self.next_checkpoint,
                         "elapsed": self.elapsed_before + time.perf_counter() - self._start},
            "history": list(self.history),
        }

    def _restore(self, saved: dict[str, Any]) -> None:
        try:
            self.sac.load_state_dict(saved["sac"])
            self.curriculum.load_state_dict(saved["curriculum"])
            saved_world = int(saved.get("world", 1))
            same_world = saved_world == self.world
            if saved["buffer"] is not None:
                self.buffer.load_state_dict(_deal_buffer(saved["buffer"], self.rank, self.world, self.buffer.capacity))
            self.collector.load_state_dict(_collector_share(saved["collector"], self.rank, self.world))
            sums = saved["episode_sums"] if self.is_main else torch.zeros_like(saved["episode_sums"])
            self.loop.episodes.sums.copy_(sums.to(self.device))
            c = saved["counters"]
            self.env_steps, self.updates = int(c["env_steps"]), int(c["updates"])
            self.update_budget = float(c["update_budget"])
            self.next_log, self.next_eval = int(c["next_log"]), int(c["next_eval"])
            self.next_checkpoint, self.elapsed_before = int(c["next_checkpoint"]), float(c["elapsed"])
            self.history = list(saved["history"])
            rng = {k: v if isinstance(v, list) else [v] for k, v in saved["rng"].items()}  # format 1: one process
            if same_world:
                torch.set_rng_state(rng["torch"][self.rank])
                self.generator.set_state(rng["generator"][self.rank])
                if "cuda" in rng and self.device.type == "cuda":
                    torch.cuda.set_rng_state(rng["cuda"][self.rank], self.device)
            else:  # another number of processes: new streams, distinct per process and from the old ones
                torch.manual_seed(self._stream_seed(self.config.seed, salt=1 + self.env_steps))
                self.generator.manual_seed(self._stream_seed(self.config.seed, salt=2 + self.env_steps))
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            raise ValueError(f"{self.checkpoint_path}: corrupt C3PO checkpoint ({type(err).__name__}: {err})") from err
        if saved["buffer"] is None:
            # Without the stored transitions, learning waits for learning_starts new ones again.
            self.buffer.offered = 0
        # Interval schedules follow the current config (they may have changed on resume).
        cfg = self.config
        self.next_log = _next_multiple(self.env_steps, cfg.log_every)
        if cfg.eval_every:
            self.next_eval = _next_multiple(self.env_steps, cfg.eval_every)
        if cfg.checkpoint_every:
            self.next_checkpoint = _next_multiple(self.env_steps, cfg.checkpoint_every)

    def save_checkpoint(self) -> None:
        """Write ``checkpoint.pt`` and ``policy.pt`` atomically (a crash mid-write leaves the previous ones).
        With several processes every one calls it, and rank 0 writes."""
        state = self.state_dict()
        error = None
        if state is not None:
            try:
                atomic_file(self.checkpoint_path, lambda f: torch.save(state, f), mode="wb")
                policy = policy_state(self)
                atomic_file(os.path.join(self.out, POLICY_FILE), lambda f: torch.save(policy, f), mode="wb")
            except OSError as err:  # disk full, permissions: every process must hear of it, not wait
                error = err
        # Nobody goes on (to resume, say) before the files are in place, or all stop if they are not.
        if self.dist is not None and self.dist.any(error is not None) and error is None:
            raise RuntimeError(f"rank 0 could not write the checkpoint in {self.out}")
        if error is not None:
            raise error


def _next_multiple(value: int, every: int) -> int:
    """The smallest multiple of ``every`` above ``value``."""
    return (value // every + 1) * every


def policy_state(trainer: Trainer) -> dict[str, Any]:
    """What ``load_policy`` needs: the actor, the normaliser and the shapes (no critics, no buffer)."""
    sac = trainer.sac
    return {
        "format": POLICY_FORMAT, "env": trainer.env_name, "env_overrides": trainer.env_overrides,
        "obs_dim": trainer.env.obs_dim, "action_dim": trainer.env.action_dim,
        "hidden": tuple(trainer.config.hidden), "normalize_obs": trainer.config.normalize_obs,
        "obs_clip": sac.config.obs_clip,
        "action_low": torch.as_tensor(trainer.task.action_low),
        "action_high": torch.as_tensor(trainer.task.action_high),
        "actor": {k: v.cpu() for k, v in sac.actor.state_dict().items()},
        "obs_norm": {k: v.cpu() for k, v in sac.obs_norm.state_dict().items()},
        "eps": float(trainer.curriculum.eps), "env_steps": trainer.env_steps,
    }


def train(env: str, goals: str | GoalSet, out: str, config: C3POConfig = C3POConfig(), *, resume: bool = False,
          progress: bool = True, **kwargs: Any) -> Trainer:
    """Build a ``Trainer`` and run it; returns the trainer (history, learner, curriculum)."""
    trainer = Trainer(env, goals, out, config, resume=resume, **kwargs)
    trainer.run(progress=progress)
    return trainer


__all__ = ["C3POConfig", "RESUMABLE_FIELDS", "Trainer", "config_from_dict", "goal_split", "load_checkpoint", "policy_state", "read_checkpoint_config", "sac_config", "train"]


# -- checkpoints across processes ------------------------------------------------------------------------


def _gather_collector(local: dict[str, Any], dist: Dist) -> dict[str, Any]:
    """One collector state for all processes' actors from each process's ``Collector.state_dict``: the
    per-env rows (task state leaves, observations, step counters, running returns) concatenated in rank
    order, the JAX keys as a per-process list, the divergence counts summed."""
    def cat(t: torch.Tensor) -> torch.Tensor:
        return torch.cat(dist.gather_host(t))

    return {"state": [cat(t) for t in local["state"]], "key": dist.gather_host(local["key"]),
            "typed_key": local["typed_key"], "obs": cat(local["obs"]), "steps": cat(local["steps"]),
            "episode_return": cat(local["episode_return"]), "diverged": sum(dist.gather_host(local["diverged"]))}


def _collector_share(saved: dict[str, Any], rank: int, world: int) -> dict[str, Any]:
    """This process's ``Collector.load_state_dict`` input from a checkpoint's global collector state:
    its slice of the env rows, its key (a new one derived from the first when the number of processes
    changed), and the divergence count on rank 0 alone (they are summed when logged)."""
    keys = saved["key"] if isinstance(saved["key"], list) else [saved["key"]]  # format 1: one process
    rows = saved["obs"].shape[0]
    if rows % world:
        raise ValueError(f"the checkpoint holds {rows} envs, not divisible by {world} processes")
    m = rows // world
    mine = slice(rank * m, (rank + 1) * m)
    if len(keys) == world:
        key = keys[rank]
    else:  # fold the rank into the first saved key: reproducible, distinct per process
        raw = jax.numpy.asarray(keys[0].numpy().astype(np.uint32))
        k = jax.random.fold_in(jax.random.wrap_key_data(raw) if saved["typed_key"] else raw, 10_000 + rank)
        key = torch.from_numpy(np.array(jax.random.key_data(k) if saved["typed_key"] else k).astype(np.int64))
    return {"state": [t[mine] for t in saved["state"]], "key": key, "typed_key": saved["typed_key"],
            "obs": saved["obs"][mine], "steps": saved["steps"][mine], "episode_return": saved["episode_return"][mine],
            "diverged": saved["diverged"] if rank == 0 else torch.zeros_like(saved["diverged"])}


def _gather_buffer(local: dict[str, Any], dist: Dist) -> list[dict[str, Any]] | None:
    """Every process's ``ReplayBuffer.state_dict`` on rank 0 (None elsewhere), in rank order."""
    fields = {name: dist.gather_ragged_to_root(local[name]) for name in ReplayBuffer.FIELDS}
    written = dist.gather_host(local["written"].reshape(1))
    offered = dist.gather_host(torch.tensor([local["offered"]], dtype=torch.int64))
    if dist.rank != 0:
        return None
    return [{**{name: fields[name][r] for name in ReplayBuffer.FIELDS}, "capacity": local["capacity"],
             "written": written[r][0], "offered": int(offered[r][0])} for r in range(dist.world)]


def _deal_buffer(segments: dict[str, Any] | list[dict[str, Any]], rank: int, world: int,
                 capacity: int) -> dict[str, Any]:
    """This process's ``ReplayBuffer.load_state_dict`` input from a checkpoint's per-process buffers: its
    own segment when the number of processes is the one saved (an exact resume), else every ``world``-th
    of all stored transitions, starting at ``rank`` (each process gets its share, as a buffer that has
    written exactly those)."""
    segments = segments if isinstance(segments, list) else [segments]  # format 1: one process
    if len(segments) == world and segments[rank]["capacity"] == capacity:
        return segments[rank]
    # Each segment oldest first (a wrapped ring starts at its write position), then all of them merged by
    # relative age, so that the new rings overwrite the oldest transitions first, as the old ones would.
    ordered, age = [], []
    for seg in segments:
        n, written = seg["obs"].shape[0], int(seg["written"])
        shift = written % seg["capacity"] if written > seg["capacity"] else 0
        ordered.append({name: seg[name].roll(-shift, 0) for name in ReplayBuffer.FIELDS})
        age.append((torch.arange(n, dtype=torch.float64) + 0.5) / max(n, 1))
    order = torch.argsort(torch.cat(age), stable=True)
    every = {name: torch.cat([seg[name] for seg in ordered])[order][rank::world] for name in ReplayBuffer.FIELDS}
    n = every["obs"].shape[0]
    if n > capacity:
        raise ValueError(f"the checkpoint's replay holds {n} transitions for this process, more than its capacity "
                         f"{capacity}")
    offered = sum(int(seg["offered"]) for seg in segments) // world
    return {**every, "capacity": capacity, "written": torch.tensor(n, dtype=torch.int64), "offered": offered}
