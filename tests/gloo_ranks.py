"""Running a check on W gloo processes on 127.0.0.1, for the distributed tests.

``run_ranks(check, world, out, *args)`` spawns W processes; each joins the process group through
``chronogem.distributed.init`` (as torchrun would set it up), calls ``check(dist, out, *args)`` and
writes the dict it returns, with its rank, to ``out/rank{r}.json``; the parent returns those dicts in
rank order. ``check`` must be a module-level function (the children import it)."""

from __future__ import annotations

import json
import os
import socket
from typing import Any, Callable

import torch


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, check: Callable[..., dict], world: int, port: int, out: str, args: tuple) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)  # W processes share a small CPU
    import chronogem  # noqa: F401  (JAX's memory setting first)
    from chronogem import distributed

    dist = distributed.init(backend="gloo")
    try:
        found = {"rank": rank, "world": dist.world, **check(dist, out, *args)}
        with open(os.path.join(out, f"rank{rank}.json"), "w") as f:
            json.dump(found, f)
    finally:
        torch.distributed.destroy_process_group()


def run_ranks(check: Callable[..., dict], world: int, out: str, *args: Any) -> list[dict]:
    torch.multiprocessing.spawn(_worker, args=(check, world, free_port(), out, args), nprocs=world, join=True)
    return [json.load(open(os.path.join(out, f"rank{r}.json"))) for r in range(world)]
