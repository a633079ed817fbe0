"""C3PO checkpoints: what a ``Trainer`` saves and restores (networks, optimisers, normaliser, curriculum,
replay, collector, random states, counters, history), across any number of processes, and the small
``policy.pt`` that ``c3po.load_policy`` reads."""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import jax
import torch

from c3po.config import C3POConfig, config_from_dict
from c3po.policy import POLICY_FILE, POLICY_FORMAT
from chronogem import bridge
from chronogem.agents import ReplayBuffer
from chronogem.distributed import Dist
from chronogem.files import load_torch

Trainer = Any  # c3po.train.Trainer (which imports this module)

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = "c3po.checkpoint/2"
READABLE_FORMATS = ("c3po.checkpoint/1", CHECKPOINT_FORMAT)  # /1: one process (buffer, key, RNG not lists)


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


def trainer_state(trainer: Trainer) -> dict[str, Any] | None:
    """Everything a resumed ``Trainer`` needs (reads the device back: checkpoint time only). With several
    processes every one must call it (it gathers their actors, replay and RNG states); rank 0 gets the
    whole run, the others None."""
    rng: dict[str, Any] = {"torch": torch.get_rng_state(), "generator": trainer.generator.get_state()}
    if trainer.device.type == "cuda":
        rng["cuda"] = torch.cuda.get_rng_state(trainer.device)
    buffer = trainer.buffer.state_dict() if trainer.config.checkpoint_replay else None
    collector = trainer.collector.state_dict()
    sums = trainer.loop.episodes.sums.clone()
    if trainer.dist is not None:
        rng = {k: trainer.dist.gather_host(v) for k, v in rng.items()}  # per process, in rank order
        buffer = _gather_buffer(buffer, trainer.dist) if buffer is not None else None
        collector = _gather_collector(collector, trainer.dist)
        sums = trainer.dist.sum(sums)
    else:
        buffer = [buffer] if buffer is not None else None
        rng = {k: [v] for k, v in rng.items()}
        collector = {**collector, "key": [collector["key"]]}
    if not trainer.is_main:
        return None
    return {
        "format": CHECKPOINT_FORMAT, "env": trainer.env_name, "env_overrides": trainer.env_overrides,
        "config": dataclasses.asdict(trainer.config), "train_goals": trainer.train_goals.clone(), "world": trainer.world,
        "sac": trainer.sac.state_dict(), "curriculum": trainer.curriculum.state_dict(),
        "buffer": buffer, "collector": collector, "rng": rng,
        "episode_sums": sums.cpu(),
        "counters": {"env_steps": trainer.env_steps, "updates": trainer.updates, "update_budget": trainer.update_budget,
                     "next_log": trainer.next_log, "next_eval": trainer.next_eval,
                     "next_checkpoint": trainer.next_checkpoint,
                     "elapsed": trainer.elapsed_before + time.perf_counter() - trainer.start_time},
        "history": list(trainer.history),
    }


def restore(trainer: Trainer, saved: dict[str, Any]) -> None:
    """Put ``saved`` (``trainer_state``'s output) into ``trainer``, in place: exactly on the same number of
    processes, with new random streams on another."""
    try:
        trainer.sac.load_state_dict(saved["sac"])
        trainer.curriculum.load_state_dict(saved["curriculum"])
        saved_world = int(saved.get("world", 1))
        same_world = saved_world == trainer.world
        if saved["buffer"] is not None:
            trainer.buffer.load_state_dict(_deal_buffer(saved["buffer"], trainer.rank, trainer.world, trainer.buffer.capacity))
        trainer.collector.load_state_dict(_collector_share(saved["collector"], trainer.rank, trainer.world))
        sums = saved["episode_sums"] if trainer.is_main else torch.zeros_like(saved["episode_sums"])
        trainer.loop.episodes.sums.copy_(sums.to(trainer.device))
        c = saved["counters"]
        trainer.env_steps, trainer.updates = int(c["env_steps"]), int(c["updates"])
        trainer.update_budget = float(c["update_budget"])
        trainer.next_log, trainer.next_eval = int(c["next_log"]), int(c["next_eval"])
        trainer.next_checkpoint, trainer.elapsed_before = int(c["next_checkpoint"]), float(c["elapsed"])
        trainer.history = list(saved["history"])
        rng = {k: v if isinstance(v, list) else [v] for k, v in saved["rng"].items()}  # format 1: one process
        if same_world:
            torch.set_rng_state(rng["torch"][trainer.rank])
            trainer.generator.set_state(rng["generator"][trainer.rank])
            if "cuda" in rng and trainer.device.type == "cuda":
                torch.cuda.set_rng_state(rng["cuda"][trainer.rank], trainer.device)
        else:  # another number of processes: new streams, distinct per process and from the old ones
            torch.manual_seed(trainer.stream_seed(trainer.config.seed, salt=1 + trainer.env_steps))
            trainer.generator.manual_seed(trainer.stream_seed(trainer.config.seed, salt=2 + trainer.env_steps))
    except (KeyError, RuntimeError, ValueError, TypeError) as err:
        raise ValueError(f"{trainer.checkpoint_path}: corrupt C3PO checkpoint ({type(err).__name__}: {err})") from err
    if saved["buffer"] is None:
        # Without the stored transitions, learning waits for learning_starts new ones again.
        trainer.buffer.offered = 0
    # Interval schedules follow the current config (they may have changed on resume).
    cfg = trainer.config
    trainer.next_log = _next_multiple(trainer.env_steps, cfg.log_every)
    if cfg.eval_every:
        trainer.next_eval = _next_multiple(trainer.env_steps, cfg.eval_every)
    if cfg.checkpoint_every:
        trainer.next_checkpoint = _next_multiple(trainer.env_steps, cfg.checkpoint_every)


def _next_multiple(value: int, every: int) -> int:
    """The smallest multiple of ``every`` above ``value``."""
    return (value // every + 1) * every


def policy_state(trainer: Trainer) -> dict[str, Any]:
    """What ``load_policy`` needs: the actor, the normaliser and the shapes (no critics, no buffer)."""
    sac = trainer.sac
    return {
        "format": POLICY_FORMAT, "env": trainer.env_name, "env_overrides": trainer.env_overrides,
        "obs_dim": trainer.env.obs_dim, "action_dim": trainer.env.action_dim,
        "velocity_dim": trainer.task.velocity_dim, "obs_tie": sac.obs_norm.tie,
        "hidden": tuple(trainer.config.hidden), "normalize_obs": trainer.config.normalize_obs,
        "obs_clip": sac.config.obs_clip,
        "action_low": torch.as_tensor(trainer.task.action_low),
        "action_high": torch.as_tensor(trainer.task.action_high),
        "actor": {k: v.cpu() for k, v in sac.actor.state_dict().items()},
        "obs_norm": {k: v.cpu() for k, v in sac.obs_norm.state_dict().items()},
        "eps": float(trainer.curriculum.eps), "env_steps": trainer.env_steps,
    }


def policy_matches(trainer: Trainer) -> bool:
    """Whether the run folder's ``policy.pt`` is the one of the trainer's state (the same env steps), so
    that a policy never belongs to another checkpoint than the one the run stands at."""
    try:
        saved = load_torch(os.path.join(trainer.out, POLICY_FILE), POLICY_FORMAT, "C3PO policy")
    except (FileNotFoundError, ValueError):
        return False
    return int(saved.get("env_steps", -1)) == trainer.env_steps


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
        k = jax.random.fold_in(bridge.key_from_torch(keys[0], saved["typed_key"]), 10_000 + rank)
        key = bridge.key_to_torch(k)[0]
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
