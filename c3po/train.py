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

import dataclasses
import math
import os
import time
from typing import Any, Callable

import jax
import torch
from torch import Tensor

from c3po import checkpoint
from c3po.checkpoint import load_checkpoint, read_checkpoint_config
from c3po.config import RESUMABLE_FIELDS, C3POConfig, config_from_dict, flat_settings
from c3po.curriculum import Curriculum
from c3po.evaluate import evaluate_success, make_evaluator
from c3po.geodesic import Geodesic
from c3po.goals import GoalTask, RewardDistance, default_fall_height, goal_states
from c3po.policy import POLICY_KIND
from c3po.report import plot_training_curves
from c3po.run_folder import RunFolder
from c3po.run_log import LOSSES, METRICS, RunLog
from chronogem import bridge, envs
from chronogem.agents import (SAC, Collector, Every, Hooks, Loop, PolicyNet, ReplayBuffer, policy_file, read_back,
                              run_loop)
from chronogem.dataset import GoalSet, load_goals, split
from chronogem.distributed import Dist, broadcast_module_
from chronogem.files import tuplify
from chronogem.interrupt import deferred_interrupt
from chronogem.report import provenance


def goal_split(env: str, goals: str | GoalSet, config: C3POConfig,
               env_overrides: dict[str, Any] | None = None) -> tuple[GoalSet, GoalSet, dict[str, Any]]:
    """Training goals, evaluation goals and the env overrides to build ``env`` with, from a goal file or
    set; a missing file, a file for another env, overrides that contradict the goal set's or too few goals
    for the split are clear errors (nothing is built here). The goal set's overrides are compared without
    the engine's fields (``envs.ENGINE_FIELDS``): a set made on MJX trains on MuJoCo C and back."""
    if env not in envs.NAMES:
        raise ValueError(f"unknown env {env!r}; valid names: {', '.join(envs.NAMES)}")
    goal_set = load_goals(goals, env=env) if isinstance(goals, str) else goals
    if goal_set.env != env:
        raise ValueError(f"the goal set is for env {goal_set.env!r}, not {env!r}")
    saved = tuplify(envs.identity_overrides(goal_set.meta.get("env_overrides")))
    given = tuplify(envs.identity_overrides(env_overrides))
    if env_overrides is not None and given != saved:  # a set made without any too
        raise ValueError(f"env overrides {given} differ from the goal set's {saved or '(none)'}")
    overrides = {**saved, **tuplify(envs.engine_overrides(env_overrides))}
    train_goals, eval_goals = split(goal_set, config.num_train_goals, config.num_eval_goals, seed=config.sac.seed)
    return train_goals, eval_goals, overrides


def _goal_inputs(goals: str | GoalSet) -> dict[str, str]:
    """The goal file a run trained on, by name, for its provenance (none for a set built in memory)."""
    path = goals if isinstance(goals, str) else goals.source
    return {"goals": path} if path is not None else {}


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
                 env_overrides: dict[str, Any] | None = None, resume: bool = False, overwrite: bool = False,
                 device: torch.device | str | None = None, dist: Dist | None = None):
        self.folder = RunFolder(out, dist)
        train_goals, eval_goals, overrides = goal_split(env, goals, config, env_overrides)
        self.dist = dist
        self.world = dist.world if dist is not None else 1
        self.rank = dist.rank if dist is not None else 0
        self.is_main = self.rank == 0
        self._reduce = dist.sum if dist is not None else None
        self.local_envs, self.local_batch, self.local_buffer = (self._share(config, name)
                                                                for name in ("num_envs", "batch_size", "buffer_size"))
        self.out = out
        self.env_name = env
        self.env_overrides = envs.identity_overrides(overrides)
        """The env's overrides as the run records them (no engine fields: ``goal_split``)."""
        self.checkpoint_path = self.folder.checkpoint_path
        saved = self.folder.claim(resume, overwrite,
                                  lambda ckpt: self._check_resumable(ckpt, config, overrides, train_goals.obs))
        self.config = config
        self.train_goals = train_goals.obs.to(torch.float32).cpu()  # (num_train_goals, obs_dim)
        self.train_goal_set = train_goals  # with their physics: what episodes may start from
        self.eval_goals = eval_goals.obs.to(torch.float32).cpu()  # (num_eval_goals, obs_dim)
        self.device = bridge.learner_device(device)
        self._build(config, overrides)
        self._evaluator: Collector | None = None
        self._eval_result: dict[str, Tensor] | None = None
        self.log_schedule = Every(config.log_every, config.log_every)
        self.eval_schedule = Every(config.eval_every, config.eval_every)
        self.checkpoint_schedule = Every(config.checkpoint_every, config.checkpoint_every)
        self.elapsed_before = 0.0  # wall seconds of the run before this process (resumed runs)
        self.history: list[dict[str, float]] = []
        self.interrupted = False
        if saved is not None:
            self.load_state_dict(checkpoint.share(saved, self.rank, self.world, self.buffer.capacity))
        self.folder.tidy()
        if saved is not None and self.folder.policy_steps() != self.env_steps:
            # A kill between the checkpoint's write and the policy's: the policy of the state resumed from.
            self.folder.save_policy(self.policy_state())
        self._last_mark = (self.env_steps, self.updates, time.perf_counter())
        self.start_time = time.perf_counter()
        self.folder.write_config({"env": self.env_name, "env_overrides": self.env_overrides, "engine": self.env.engine,
                                  "config": dataclasses.asdict(config),
                                  **provenance(_goal_inputs(goals))})
        self.log_file: RunLog | None = None
        if self.is_main:
            self.log_file = RunLog(out, config, self.env_steps if saved is not None else None, config.tensorboard)

    def _reward_distance(self, config: C3POConfig) -> RewardDistance | None:
        """The reward's distance of ``config.reward_distance``: None for the squared straight one, else the
        maze's shortest paths around its walls (``c3po.geodesic``), squared or not."""
        if config.reward_distance == "squared":
            return None
        if getattr(self.env, "walls", None) is None:
            raise ValueError(f"reward_distance {config.reward_distance!r}: {self.env_name} has no walls to go "
                             f"around (the maze has)")
        path = Geodesic(self.env.walls, device=self.device)
        return path if config.reward_distance == "path" else lambda p, g: path(p, g) ** 2

    def _build(self, config: C3POConfig, overrides: dict[str, Any]) -> None:
        """The env, curriculum, goal task, learner, replay, collector and their loop (this process's share)."""
        dist = self.dist
        torch.manual_seed(config.sac.seed)  # the same on every process: identical networks from the start
        generator = torch.Generator(device=self.device).manual_seed(self.stream_seed(config.sac.seed))
        self.env = envs.make(self.env_name, **overrides)
        self.fall_height = default_fall_height(self.env_name, config.fall_height)
        self.curriculum = Curriculum(config.initial_eps, config.eps_threshold, config.eps_multiplier,
                                     config.success_window, self.device)
        starts = goal_states(self.env, self.train_goal_set) if config.start_from_goals else None
        self.task = GoalTask(self.env, self.train_goals.numpy(), self.curriculum.eps, self.fall_height,
                             config.fall_penalty, observe_velocity=config.observe_velocity,
                             reward_distance=self._reward_distance(config), starts=starts,
                             start_share=config.start_from_goals)
        self.sac = SAC(self.task.obs_dim, self.task.action_dim, self.task.action_low, self.task.action_high,
                       config.sac, self.device, grad_mean=dist.mean if dist is not None else None,
                       obs_tie=self.task.goal_tie() if config.tie_goal_norm else None)
        if dist is not None:  # identical already (same seed); made certain, since every step assumes it
            broadcast_module_(self.sac.modules(), dist)
            # From here on each process draws its own actions and policy noise.
            torch.manual_seed(self.stream_seed(config.sac.seed, salt=-1))
        buffer = ReplayBuffer(self.local_buffer, self.task.obs_dim, self.task.action_dim, self.device)
        key_collect, self._key_eval = jax.random.split(jax.random.key(config.sac.seed))
        if dist is not None:  # each process's actors start from their own states
            key_collect = jax.random.fold_in(key_collect, self.rank)
        collector = Collector(self.task, self.local_envs, config.episode_length, key_collect, self.device)
        self.loop = Loop(self.sac, buffer, collector, self.local_batch, generator, world=self.world,
                         reduce=self._reduce, reward_scale=config.reward_scale,
                         relabel=self.task.relabel if config.relabel_success else None)
        self.buffer, self.collector, self.generator = buffer, collector, generator

    # -- construction helpers -----------------------------------------------------------------------------

    def _share(self, config: C3POConfig, name: str) -> int:
        """This process's share of a global size; an error unless the number of processes divides it."""
        value = flat_settings(config)[name]
        if value % self.world:
            raise ValueError(f"C3PO's {name}={value} must be divisible by the number of processes ({self.world})")
        return value // self.world

    def stream_seed(self, seed: int, salt: int = 0) -> int:
        """The seed of this process's replay-sampling stream: the config's on one process (unchanged from
        a single-process run), distinct per process otherwise (``salt`` starts new streams on resume)."""
        return seed if self.world == 1 and salt == 0 else int(hash((seed, self.rank, self.world, salt)) % 2**62)

    @property
    def env_steps(self) -> int:
        """Transitions collected so far on all processes (the loop's count)."""
        return self.loop.env_steps

    @property
    def updates(self) -> int:
        return self.loop.updates

    def _check_resumable(self, saved: dict[str, Any], config: C3POConfig, overrides: dict[str, Any],
                         train_goals: Tensor) -> None:
        path = self.checkpoint_path
        if saved["env"] != self.env_name:
            raise ValueError(f"{path} is a run on env {saved['env']!r}, not {self.env_name!r}")
        if tuplify(envs.identity_overrides(saved["env_overrides"])) != tuplify(envs.identity_overrides(overrides)):
            raise ValueError(f"{path} was trained with env overrides {saved['env_overrides']}, not "
                             f"{envs.identity_overrides(overrides)}")
        old, new = flat_settings(config_from_dict(saved["config"])), flat_settings(config)
        changed = [n for n in new if n not in RESUMABLE_FIELDS and old[n] != new[n]]
        if changed:
            detail = ", ".join(f"{n}: {old[n]!r} -> {new[n]!r}" for n in changed)
            raise ValueError(f"cannot resume {path} with a different config ({detail}); only "
                             f"{sorted(RESUMABLE_FIELDS)} may change")
        if not torch.equal(saved["train_goals"], train_goals.to(torch.float32).cpu()):
            raise ValueError(f"{path} was trained on other goals than this goal file's training split")

    # -- the loop -----------------------------------------------------------------------------------------

    def policy(self, obs: Tensor) -> Tensor:
        """The stochastic training policy on policy observations (num, 2 * obs_dim)."""
        return self.sac.act(obs)

    def step(self) -> dict[str, Tensor]:
        """One iteration: ``Loop.step`` (a transition from every env, the replay, the updates), then the
        curriculum folds in the episodes that finished. Returns the collected batch. No host
        synchronisation."""
        batch = self.loop.step()
        self._fold_in(batch)
        return batch

    def _fold_in(self, batch: dict[str, Tensor]) -> None:
        # Success is the only termination, so a finished episode succeeded iff it terminated.
        self.curriculum.update(batch["terminated"], batch["episode_done"], reduce=self._reduce)

    def run(self, progress: bool = True,
            callback: Callable[[dict[str, float], "Trainer"], bool | None] | None = None) -> list[dict[str, float]]:
        """Train up to ``config.total_env_steps`` (``chronogem.agents.run_loop``), logging, evaluating and
        checkpointing at their intervals, and checkpoint at the end. ``callback`` gets every metrics record;
        returning True stops the run (checkpointed). Ctrl-C stops it too, checkpointed, with ``interrupted``
        set. ``config.precision`` is in force throughout (``chronogem.precision``). Returns the history."""
        cfg, dist = self.config, self.dist
        logged_at = [self.env_steps]

        def after_step(loop: Loop, batch: dict[str, Tensor]) -> None:
            self._fold_in(batch)
            if self.eval_schedule.due(self.env_steps):
                self._eval_result = self.evaluate(self._eval_key())

        def on_log(record: dict[str, float], loop: Loop) -> bool:
            logged_at[0] = self.env_steps
            stop = bool(callback is not None and callback(record, self))
            return dist.any(stop) if dist is not None else stop  # every process stops at the same step, or none

        def end_step(loop: Loop) -> bool:
            if self.env_steps < cfg.total_env_steps and self.checkpoint_schedule.due(self.env_steps):
                self.save_checkpoint()
            # A Ctrl-C may reach the processes at different steps: they agree on it each step.
            self.interrupted = self.interrupted or (interrupted() if dist is None else dist.any(interrupted()))
            return self.interrupted

        hooks = Hooks(after_step=after_step, read=lambda loop, elapsed: self.log(), on_log=on_log, end_step=end_step,
                      shown=("success_rate_running", "eps", "episode_return"))
        try:
            with deferred_interrupt() as interrupted:
                run_loop(self.loop, cfg.total_env_steps, progress and self.is_main, self.log_schedule, hooks, "C3PO")
                if logged_at[0] != self.env_steps:
                    self.log()
                self.save_checkpoint()
                self._plot_curves()
        finally:
            if self.log_file is not None:
                self.log_file.flush()
        return self.history

    def _plot_curves(self) -> None:
        """``training.png`` beside ``metrics.csv`` (rank 0): success rate and eps against env steps."""
        if not self.is_main or not os.path.isfile(os.path.join(self.out, METRICS)):
            return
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
                                             jax.random.key(0), self.device,
                                             observe_velocity=self.config.observe_velocity)
        thresholds = torch.tensor(eps if eps is not None else self.config.eval_eps, dtype=torch.float32)
        if policy is None:
            policy = lambda o: self.sac.act(o, deterministic=True)  # noqa: E731
        return evaluate_success(self._evaluator, policy, key, thresholds)

    def _read_back(self) -> dict[str, list[float]]:
        """Every number a log record needs, packed on the device and read back at once, by name: episode
        sums and divergences (summed over processes), the curriculum (global already), the last losses
        (averaged over processes) and the pending evaluation's results."""
        cur = self.curriculum
        counts = torch.cat([self.loop.episodes.take(), self.collector.diverged.double()[None]])
        counts = self._reduce(counts) if self._reduce is not None else counts
        losses = (torch.stack([self.loop.losses[n].double() for n in LOSSES]) if self.loop.losses else
                  torch.full((len(LOSSES),), math.nan, dtype=torch.float64, device=self.device))
        losses = self.dist.mean(losses) if self.dist is not None else losses
        parts = {"counts": counts, "curriculum": torch.stack([cur.rate.double(), cur.eps.double(), cur.anneals.double()]),
                 "losses": losses}
        if self._eval_result is not None:
            ev = self._eval_result
            parts["eval"] = torch.cat([ev["success"].double(), torch.stack([ev["min_distance"], ev["final_distance"]])
                                       .double()])
        return read_back(parts)

    def log(self) -> dict[str, float]:
        """Read the statistics back (the one host synchronisation of a log interval), append a record to
        the history, the CSV and TensorBoard, and return it."""
        got = self._read_back()
        total_return, total_length, count, wins, diverged = got["counts"]
        rate, eps, anneals = got["curriculum"]
        now = time.perf_counter()
        steps0, updates0, t0 = self._last_mark
        dt = max(now - t0, 1e-9)
        record: dict[str, float] = {
            "env_steps": self.env_steps, "updates": self.updates, "episodes": int(count),
            "success_rate": wins / count if count else math.nan, "success_rate_running": rate, "eps": eps,
            "anneals": int(anneals), "episode_return": total_return / count if count else math.nan,
            "episode_length": total_length / count if count else math.nan, "diverged": int(diverged),
            **dict(zip(LOSSES, got["losses"])), "env_steps_per_s": (self.env_steps - steps0) / dt,
            "updates_per_s": (self.updates - updates0) / dt, "time_s": self.elapsed_before + now - self.start_time,
        }
        if "eval" in got:
            k = len(self.config.eval_eps)
            record.update({f"eval_success@{e:g}": v for e, v in zip(self.config.eval_eps, got["eval"][:k])})
            record["eval_min_distance"], record["eval_final_distance"] = got["eval"][k:k + 2]
            self._eval_result = None
        self._last_mark = (self.env_steps, self.updates, now)
        self.history.append(record)
        if self.log_file is not None:
            self.log_file.write(record)
        return record

    # -- checkpoints --------------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """This process's part of a checkpoint (``c3po.checkpoint.PARTS``): the run's identity and each
        object's own ``state_dict``, with this process's replay, envs and random states. Reads the device
        back: checkpoint time only."""
        rng: dict[str, Tensor] = {"torch": torch.get_rng_state(), "generator": self.generator.get_state()}
        if self.device.type == "cuda":
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        elapsed = self.elapsed_before + time.perf_counter() - self.start_time
        return {"env": self.env_name, "env_overrides": self.env_overrides, "config": dataclasses.asdict(self.config),
                "train_goals": self.train_goals.clone(), "world": self.world, "sac": self.sac.state_dict(),
                "curriculum": self.curriculum.state_dict(), "loop": self.loop.state_dict(),
                "buffer": self.buffer.state_dict() if self.config.checkpoint_replay else None,
                "collector": self.collector.state_dict(), "rng": rng, "history": list(self.history),
                "schedule": {"next_log": self.log_schedule.next, "next_eval": self.eval_schedule.next,
                             "next_checkpoint": self.checkpoint_schedule.next, "elapsed": elapsed}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from this process's part of a checkpoint (``c3po.checkpoint.share``): exactly, or with
        new random streams where ``state["rng"]`` is None (another number of processes)."""
        try:
            self.sac.load_state_dict(state["sac"])
            self.curriculum.load_state_dict(state["curriculum"])
            self.loop.load_state_dict(state["loop"])
            if state["buffer"] is not None:
                self.buffer.load_state_dict(state["buffer"])
            self.collector.load_state_dict(state["collector"])
            schedule = state["schedule"]
            self.log_schedule.next, self.eval_schedule.next = int(schedule["next_log"]), int(schedule["next_eval"])
            self.checkpoint_schedule.next = int(schedule["next_checkpoint"])
            self.elapsed_before = float(schedule["elapsed"])
            self.history = list(state["history"])
            rng = state["rng"]
            if rng is not None:
                torch.set_rng_state(rng["torch"])
                self.generator.set_state(rng["generator"])
                if "cuda" in rng and self.device.type == "cuda":
                    torch.cuda.set_rng_state(rng["cuda"], self.device)
            else:  # new streams, distinct per process and from the old ones
                torch.manual_seed(self.stream_seed(self.config.sac.seed, salt=1 + self.env_steps))
                self.generator.manual_seed(self.stream_seed(self.config.sac.seed, salt=2 + self.env_steps))
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            raise ValueError(f"{self.checkpoint_path}: corrupt C3PO checkpoint ({type(err).__name__}: {err})") from err
        if state["buffer"] is None:  # without the stored transitions, learning waits for learning_starts again
            self.buffer.offered = 0
        # Interval schedules follow the current config (they may have changed on resume).
        cfg = self.config
        self.log_schedule = Every(cfg.log_every, _next_multiple(self.env_steps, cfg.log_every))
        for name, every in (("eval_schedule", cfg.eval_every), ("checkpoint_schedule", cfg.checkpoint_every)):
            if every:
                setattr(self, name, Every(every, _next_multiple(self.env_steps, every)))

    def save_checkpoint(self) -> None:
        """Write ``checkpoint.pt`` and the ``policy.pt`` of the same state (``RunFolder.save``). With several
        processes every one calls it, and rank 0 writes."""
        self.folder.save(checkpoint.gather(self.state_dict(), self.dist), self.policy_state)

    def save_policy(self) -> None:
        """Write ``policy.pt`` (rank 0) atomically: the actor and normaliser as they are now."""
        self.folder.save_policy(self.policy_state())

    def policy_state(self) -> dict[str, Any]:
        """What ``load_policy`` needs: the actor, the normaliser and the shapes (no critics, no buffer)."""
        meta = {"kind": POLICY_KIND, "env": self.env_name, "env_overrides": self.env_overrides,
                "obs_dim": self.env.obs_dim, "velocity_dim": self.task.velocity_dim,
                "eps": float(self.curriculum.eps), "env_steps": self.env_steps}
        return policy_file(PolicyNet(self.sac.actor, self.sac.obs_norm, self.config.sac.normalize_obs, meta))


def _next_multiple(value: int, every: int) -> int:
    """The smallest multiple of ``every`` above ``value``."""
    return (value // every + 1) * every


def train(env: str, goals: str | GoalSet, out: str, config: C3POConfig = C3POConfig(), *, resume: bool = False,
          progress: bool = True, **kwargs: Any) -> Trainer:
    """Build a ``Trainer`` and run it; returns the trainer (history, learner, curriculum)."""
    trainer = Trainer(env, goals, out, config, resume=resume, **kwargs)
    trainer.run(progress=progress)
    return trainer


__all__ = ["C3POConfig", "RESUMABLE_FIELDS", "Trainer", "config_from_dict", "goal_split", "load_checkpoint", "read_checkpoint_config", "train"]


