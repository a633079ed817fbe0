"""The one off-policy training loop: ``Loop.step`` is what C3PO's Trainer, RND, SMM and the imitation
experts all call, each adding only what differs (their reward, curriculum or bonus) around it.

One step: the policy acts (uniform random actions until learning starts) and the env step is dispatched
to JAX; the iteration's gradient updates are queued on torch's stream, so that on a GPU the env step and
the updates run at the same time; then the step is finished (rewards, resets), the observation
normaliser advanced and the batch stored. The updates of a step therefore learn from the buffer as it was
before the step's own transitions (one vectorised step behind), and act with the actor of the previous
step's updates. No host synchronisation: the host reads the device only when the caller logs.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable

import jax
import torch
from torch import Tensor
from tqdm import tqdm

from chronogem import bridge
from chronogem.agents.collector import Collector, Policy, Task, uniform_policy
from chronogem.agents.config import SACConfig, resolve_update_mode
from chronogem.agents.learner import SAC, Losses
from chronogem.agents.replay import ReplayBuffer
from chronogem.agents.updates import Relabel, make_updates
from chronogem.precision import matmul_precision

Reduce = Callable[[Tensor], Tensor]  # a sum over processes (chronogem.distributed.Dist.sum)


def read_back(parts: dict[str, Tensor]) -> dict[str, list[float]]:
    """Device tensors read to the host in one synchronisation: each flattened to float64 on the first
    part's device, concatenated, read with one ``tolist``, and split back by name (a list per part)."""
    if not parts:
        return {}
    device = next(iter(parts.values())).device
    flat = [p.detach().reshape(-1).to(device=device, dtype=torch.float64) for p in parts.values()]
    values = torch.cat(flat).tolist()
    out, start = {}, 0
    for name, p in zip(parts, flat):
        out[name], start = values[start:start + p.numel()], start + p.numel()
    return out


class EpisodeSums:
    """Sums over the episodes finished since the last ``take``, on the device: return, length, count,
    and how many ended by termination (C3PO's successes)."""

    NAMES = ("return", "length", "episodes", "terminated")

    def __init__(self, device: torch.device):
        self.sums = torch.zeros(len(self.NAMES), dtype=torch.float64, device=device)

    def add(self, batch: dict[str, Tensor]) -> None:
        done = batch["episode_done"]
        self.sums += torch.stack([batch["episode_return"].sum(), batch["episode_length"].sum(), done.sum(),
                                  (batch["terminated"] & done).sum()]).to(torch.float64)

    def take(self) -> Tensor:
        """(4,) the sums so far, and start again from zero."""
        sums = self.sums.clone()
        self.sums.zero_()
        return sums

    def state_dict(self) -> dict[str, Tensor]:
        return {"sums": self.sums.cpu().clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.sums.copy_(state["sums"].to(self.sums.device))


class Loop:
    """SAC, its replay buffer and a collector, stepped together (see the module docstring).

    ``batch_size`` is this process's minibatch; with several processes (``world`` > 1, ``reduce`` their
    sum) the normaliser merges every process's observations and learning starts once ``learning_starts``
    transitions were offered on all of them together. ``relabel`` rewrites every sampled minibatch before
    its update (inside a captured graph too, so it must not synchronise). ``reward_scale`` multiplies the
    stored rewards."""

    def __init__(self, sac: SAC, buffer: ReplayBuffer, collector: Collector, batch_size: int,
                 generator: torch.Generator | None, *, relabel: Relabel | None = None, world: int = 1,
                 reduce: Reduce | None = None, reward_scale: float = 1.0):
        cfg = sac.config
        self.sac, self.buffer, self.collector = sac, buffer, collector
        self.world = world
        self.reduce = reduce
        self.reward_scale = reward_scale
        self.mode = resolve_update_mode(cfg.update_mode, sac.device, data_parallel=sac.grad_mean is not None)
        block = max(1, int(cfg.updates_per_step))
        self.run_updates = make_updates(sac, buffer, batch_size, generator, self.mode, relabel, block)
        self.random_policy = uniform_policy(collector.task.action_low, collector.task.action_high, sac.device)
        self.episodes = EpisodeSums(sac.device)
        self.losses: Losses = {}
        self.env_steps = 0
        """Transitions collected on all processes."""
        self.updates = 0
        self.update_budget = 0.0
        """The fraction of an update carried over to the next step (fractional ``updates_per_step``)."""

    COUNTERS = ("env_steps", "updates", "update_budget")

    def state_dict(self) -> dict[str, Any]:
        """The loop's own counters and its unread episode sums (the learner, buffer and collector it steps
        have their own ``state_dict``: a checkpoint assembles them, per process where they differ)."""
        return {**{name: getattr(self, name) for name in self.COUNTERS}, "episodes": self.episodes.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env_steps, self.updates = int(state["env_steps"]), int(state["updates"])
        self.update_budget = float(state["update_budget"])
        self.episodes.load_state_dict(state["episodes"])

    def offered(self) -> int:
        """Transitions offered to the replay so far on all processes."""
        return self.buffer.offered * self.world

    def learning(self) -> bool:
        return self.offered() >= self.sac.config.learning_starts

    def policy(self) -> Policy:
        """Uniform random actions until the first update; the learner's stochastic policy from then on,
        also while a run resumed without its replay refills the buffer."""
        return self.sac.act if self.updates > 0 or self.learning() else self.random_policy

    def due_updates(self) -> int:
        """How many updates this step takes (``updates_per_step`` on average, once learning started)."""
        if not self.learning():
            return 0
        self.update_budget += self.sac.config.updates_per_step
        n = int(self.update_budget)
        self.update_budget -= n
        return n

    def step(self) -> dict[str, Tensor]:
        """One iteration (see the module docstring); returns the collected batch (``Collector.finish``)."""
        pending = self.collector.begin(self.policy())
        n = self.due_updates()
        if n:
            self.losses = self.run_updates(n)
            self.updates += n
        batch = self.collector.finish(pending)
        self.sac.obs_norm.update(batch["obs"], reduce=self.reduce)
        self.buffer.add(batch["obs"], batch["action"], batch["reward"] * self.reward_scale, batch["next_obs"],
                        batch["terminated"], keep=batch["keep"])
        self.episodes.add(batch)
        self.env_steps += self.collector.num_envs * self.world
        return batch

    def read(self, extra: dict[str, Tensor] | None = None) -> dict[str, float]:
        """The one host read of a log interval (one process): env_steps, updates, episode_return and
        episode_length (means over episodes finished since the last read, NaN if none), episodes,
        terminated, diverged, the last update's losses, and ``extra``'s () tensors."""
        got = read_back({"counts": torch.cat([self.episodes.take(), self.collector.diverged.reshape(1).double()]),
                         **self.losses, **(extra or {})})
        total_return, total_length, count, terminated, diverged = got.pop("counts")
        record: dict[str, float] = {
            "env_steps": self.env_steps, "updates": self.updates,
            "episode_return": total_return / count if count else math.nan,
            "episode_length": total_length / count if count else math.nan,
            "episodes": int(count), "terminated": int(terminated), "diverged": int(diverged),
        }
        record.update({name: value[0] for name, value in got.items()})
        return record


def build_loop(task: Task, config: SACConfig, num_envs: int, episode_length: int, buffer_size: int,
               device: torch.device, seed: int, relabel: Relabel | None = None) -> Loop:
    """A one-process loop on ``task``: the learner, a buffer of ``buffer_size``, a collector keyed by
    ``seed`` and the replay generator seeded with it."""
    sac = SAC(task.obs_dim, task.action_dim, task.action_low, task.action_high, config, device)
    buffer = ReplayBuffer(buffer_size, task.obs_dim, task.action_dim, device)
    collector = Collector(task, num_envs, episode_length, jax.random.key(seed), device)
    generator = torch.Generator(device=device).manual_seed(seed)
    return Loop(sac, buffer, collector, config.batch_size, generator, relabel=relabel)


@dataclasses.dataclass
class Every:
    """A cadence in env steps: due once the count reaches ``next``, which then moves on by ``every``;
    ``every`` = 0: never due."""

    every: int
    next: int

    def due(self, env_steps: int) -> bool:
        if not self.every or env_steps < self.next:
            return False
        self.next += self.every
        return True


def timed_read(loop: Loop, elapsed: float) -> dict[str, float]:
    """``Loop.read`` with the wall seconds since the run started (time_s) and the steps per second."""
    return {**loop.read(), "time_s": elapsed, "steps_per_s": loop.env_steps / max(elapsed, 1e-9)}


@dataclasses.dataclass(frozen=True)
class Hooks:
    """What a learner adds around ``run_loop``, the driver its training runs through. The step hooks read
    nothing back from the device; each may return True to stop the run."""

    after_step: Callable[[Loop, dict[str, Tensor]], bool | None] | None = None
    """After every vectorised step, with its batch: a bonus learns from the next observations, a
    curriculum counts successes, an evaluation runs when due, a snapshot of the policy is taken."""

    read: Callable[[Loop, float], dict[str, float]] = timed_read
    """A log record from the loop and the wall seconds since ``run_loop`` started: the one read-back of a
    log interval."""

    on_log: Callable[[dict[str, float], Loop], bool | None] | None = None
    """Gets each record as it is logged."""

    end_step: Callable[[Loop], bool | None] | None = None
    """Last in every step, after its log if any: a checkpoint when due, a Ctrl-C noticed."""

    shown: tuple[str, ...] = ("episode_return", "q")
    """The record's values the progress bar shows."""


def run_loop(loop: Loop, total_env_steps: int, progress: bool = True, log_every: int | Every = 10_000,
             hooks: Hooks = Hooks(), desc: str = "SAC") -> list[dict[str, float]]:
    """``loop.step`` until ``total_env_steps`` transitions, with ``hooks`` around each step. When
    ``log_every`` is due (transitions; an ``Every`` the caller keeps, e.g. in a checkpoint) and at the end,
    the host reads a record back once (``hooks.read``) and appends it to the history, which is returned.
    The learner's ``config.precision`` is in force throughout (``chronogem.precision``)."""

    history: list[dict[str, float]] = []
    schedule = log_every if isinstance(log_every, Every) else Every(log_every, loop.env_steps + log_every)
    start = time.perf_counter()
    with (matmul_precision(loop.sac.config.precision, loop.sac.device),
          tqdm(total=total_env_steps, initial=min(loop.env_steps, total_env_steps), desc=desc, unit="step",
               disable=not progress, dynamic_ncols=True) as bar):
        while loop.env_steps < total_env_steps:
            batch = loop.step()
            stop = bool(hooks.after_step is not None and hooks.after_step(loop, batch))
            bar.update(loop.collector.num_envs * loop.world)
            if loop.env_steps >= schedule.next or loop.env_steps >= total_env_steps:
                schedule.next += schedule.every
                record = hooks.read(loop, time.perf_counter() - start)
                history.append(record)
                bar.set_postfix({k: f"{record.get(k, math.nan):.3g}" for k in hooks.shown})
                stop = bool(hooks.on_log is not None and hooks.on_log(record, loop)) or stop
            stop = bool(hooks.end_step is not None and hooks.end_step(loop)) or stop
            if stop:
                break
    return history


def train(task: Task, config: SACConfig, total_env_steps: int, num_envs: int, episode_length: int,
          device: torch.device | str | None = None, progress: bool = True, log_every: int = 10_000,
          callback: Callable[[dict[str, float], SAC], bool | None] | None = None,
          ) -> tuple[SAC, list[dict[str, float]]]:
    """Train SAC on ``task`` with ``num_envs`` parallel envs for ``total_env_steps`` transitions:
    ``build_loop`` then ``run_loop``. ``device`` is where torch learns (``bridge.learner_device``). Torch
    is seeded here, from ``config.seed``."""
    if total_env_steps < 1 or num_envs < 1:
        raise ValueError(f"train: total_env_steps and num_envs must be >= 1, got {total_env_steps}, {num_envs}")
    device = bridge.learner_device(device)
    torch.manual_seed(config.seed)
    loop = build_loop(task, config, num_envs, episode_length, min(config.buffer_size, max(total_env_steps, num_envs)),
                      device, config.seed)
    hooks = Hooks(on_log=None if callback is None else lambda record, _loop: callback(record, _loop.sac))
    return loop.sac, run_loop(loop, total_env_steps, progress, log_every, hooks)
