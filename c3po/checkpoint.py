"""C3PO checkpoints on disk: the file, its layout, and the parts of every process assembled into one
(``gather``) and dealt back out to any number of processes (``share``). What goes in is each object's own
``state_dict`` (learner, curriculum, loop, replay, collector), which ``c3po.Trainer`` collects."""

from __future__ import annotations

import os
from typing import Any

import jax
import torch

from c3po.config import C3POConfig, config_from_dict
from chronogem import bridge
from chronogem.agents import ReplayBuffer
from chronogem.distributed import Dist

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = "c3po.checkpoint/4"
OLD_FORMATS = ("c3po.checkpoint/1", "c3po.checkpoint/2", "c3po.checkpoint/3")  # other layouts of the same parts: refused, not migrated
PARTS = ("env", "env_overrides", "config", "train_goals", "world", "sac", "curriculum", "loop", "buffer", "collector",
         "rng", "schedule", "history")
"""A checkpoint's entries beside ``format``: the run's identity, then each object's ``state_dict``. ``buffer``
(None when the replay is not saved), ``collector`` and ``rng`` hold every process's part; the rest is the
same on every process (``loop``'s episode sums: summed over them)."""


def load_checkpoint(path: str) -> dict[str, Any]:
    """A checkpoint written by ``c3po.Trainer``; a missing, corrupt, foreign or older-layout file is a clear
    error."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path}: nothing to resume")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds (pickle, zip, EOF, runtime) for a damaged file
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({type(err).__name__}: {err})") from err
    found = ckpt.get("format") if isinstance(ckpt, dict) else None
    if found in OLD_FORMATS:
        raise ValueError(f"{path}: a checkpoint of the older layout {found!r}; this version resumes "
                         f"{CHECKPOINT_FORMAT!r} only: start the run again, or resume it with the version that wrote it")
    if found != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a C3PO checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    missing = sorted(set(PARTS) - set(ckpt))
    if missing:
        raise ValueError(f"{path}: corrupt C3PO checkpoint, missing {missing}")
    return ckpt


def read_checkpoint_config(out: str) -> C3POConfig:
    """The config of the run whose checkpoint is in folder ``out``."""
    return config_from_dict(load_checkpoint(os.path.join(out, CHECKPOINT))["config"])


def gather(local: dict[str, Any], dist: Dist | None) -> dict[str, Any] | None:
    """The checkpoint of a run from each process's part (``Trainer.state_dict``: ``PARTS``, with this
    process's ``buffer``, ``collector``, ``rng`` and episode sums): those gathered in rank order, the rest
    from rank 0. Every process calls it; rank 0 gets the checkpoint, the others None."""
    buffer, collector, rng = local["buffer"], local["collector"], local["rng"]
    sums = local["loop"]["episodes"]["sums"]
    if dist is not None:
        rng = {k: dist.gather_host(v) for k, v in rng.items()}
        buffer = _gather_buffer(buffer, dist) if buffer is not None else None
        collector = _gather_collector(collector, dist)
        sums = dist.sum(sums)
        if dist.rank != 0:
            return None
    else:
        buffer = [buffer] if buffer is not None else None
        rng = {k: [v] for k, v in rng.items()}
        collector = {**collector, "key": [collector["key"]]}
    loop = {**local["loop"], "episodes": {"sums": sums.cpu()}}
    return {"format": CHECKPOINT_FORMAT, **local, "loop": loop, "buffer": buffer, "collector": collector, "rng": rng}


def share(saved: dict[str, Any], rank: int, world: int, capacity: int) -> dict[str, Any]:
    """Process ``rank``'s part of checkpoint ``saved`` on ``world`` processes (``Trainer.load_state_dict``'s
    input): its replay (re-dealt, oldest first, when ``world`` is not the saved one; ``capacity`` its
    buffer's), its envs and key, its random states (None on another number of processes: new streams
    then), and the unread episode sums on rank 0 alone (they are summed when logged)."""
    same_world = int(saved["world"]) == world
    sums = saved["loop"]["episodes"]["sums"]
    return {**saved, "buffer": _deal_buffer(saved["buffer"], rank, world, capacity) if saved["buffer"] is not None
            else None,
            "collector": _collector_share(saved["collector"], rank, world),
            "rng": {k: v[rank] for k, v in saved["rng"].items()} if same_world else None,
            "loop": {**saved["loop"], "episodes": {"sums": sums if rank == 0 else torch.zeros_like(sums)}}}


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
    keys = saved["key"]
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


def _deal_buffer(segments: list[dict[str, Any]], rank: int, world: int, capacity: int) -> dict[str, Any]:
    """This process's ``ReplayBuffer.load_state_dict`` input from a checkpoint's per-process buffers: its
    own segment when the number of processes is the one saved (an exact resume), else every ``world``-th
    of all stored transitions, starting at ``rank`` (each process gets its share, as a buffer that has
    written exactly those)."""
    if len(segments) == world and segments[rank]["capacity"] == capacity:
        return segments[rank]
    # Each segment oldest first, then all of them merged by relative age, so that the new rings overwrite
    # the oldest transitions first, as the old ones would.
    ordered = [ReplayBuffer.oldest_first(seg) for seg in segments]
    age = [(torch.arange(len(seg["obs"]), dtype=torch.float64) + 0.5) / max(len(seg["obs"]), 1) for seg in ordered]
    order = torch.argsort(torch.cat(age), stable=True)
    every = {name: torch.cat([seg[name] for seg in ordered])[order][rank::world] for name in ReplayBuffer.FIELDS}
    if every["obs"].shape[0] > capacity:
        raise ValueError(f"the checkpoint's replay holds {every['obs'].shape[0]} transitions for this process, more "
                         f"than its capacity {capacity}")
    offered = sum(int(seg["offered"]) for seg in segments) // world
    return ReplayBuffer.written_in_order(every, capacity, offered)
