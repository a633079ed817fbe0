"""ChronoGEM over several processes (one per device), on torch.distributed, launched by ``torchrun``.

Each of the W processes simulates N/W of the N states in JAX on its own device; everything that crosses
processes is a torch collective (NCCL on GPUs, gloo on CPUs), and JAX values reach it only through
``chronogem.bridge``. What is global, and how:

- the density model: one model, trained data-parallel. Every process builds it from the same seed, the
  standardisation is that of all N*K candidates (masked sums, then centred squares, all-reduced), and
  each optimiser step all-reduces the flattened gradients with the loss sum and the valid count, so the
  step is that of the masked mean loss over the global minibatch (``density.fit(..., reduce=dist.sum)``).
  Every process holds N/W*K candidates, so all run the same number of steps; each uses ``batch_size / W``
  rows per step, so the global minibatch and the number of steps per epoch are those of one process.
- resampling: exact. The W*N*K log-densities are all-gathered (in rank order: global candidate index
  ``r * N/W*K + i`` is candidate i of rank r), every process computes the same tempering exponent, the
  same weights and the same N draws with the same seeded generator (its use is the same on every process,
  so it stays in step), and process r keeps draws ``r*N/W ... (r+1)*N/W - 1`` of the list in the order
  it was drawn (not sorted). Concatenated over ranks that is the single-process index list, exactly.
- states move with one padded ``all_to_all_single`` per state leaf (gloo supports it in this torch): each
  process sends each other process an N/W-row block (padding included), so a process sends and receives
  N rows per leaf per step, against W*N*K for an all-gather of every candidate.
- ancestry: parents are global indices among the previous step's N survivors (draw ``p`` of the list is
  survivor ``p``), so gathering the N/W-row pieces in rank order gives the single-process ancestry.

The per-step cost is three small collectives (scores, standardisation) plus one per fit step and one per
state leaf; no host synchronisation is added to the loop on one process, and none beyond the existing
one-line summary on several.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax
import torch
import torch.distributed as torch_dist
import torch.nn.functional as F

from chronogem import bridge

PyTree = Any


@dataclasses.dataclass(frozen=True)
class Dist:
    """This process's place in the process group."""

    rank: int
    """This process's index, 0 ... world - 1 (rank 0 writes the files)."""

    world: int
    """W: the number of processes."""

    group: Any = None
    """The torch.distributed process group (None: the default one)."""

    control: Any = None
    """A gloo group over the same processes for small host-side values (flags, RNG states), so that they
    never touch a GPU stream; None: ``group`` (right when that is gloo already)."""

    def sum(self, t: torch.Tensor) -> torch.Tensor:
        """The element-wise sum of ``t`` over every process (a new tensor: ``t`` may alias a JAX buffer)."""
        out = t.clone()
        torch_dist.all_reduce(out, op=torch_dist.ReduceOp.SUM, group=self.group)
        return out

    def mean(self, t: torch.Tensor) -> torch.Tensor:
        """The element-wise mean of ``t`` over every process (data-parallel gradients)."""
        return self.sum(t) / self.world

    def broadcast_(self, t: torch.Tensor, src: int = 0) -> torch.Tensor:
        """Overwrite ``t`` in place with process ``src``'s ``t``; returns it."""
        torch_dist.broadcast(t, src, group=self.group)
        return t

    def barrier(self) -> None:
        """Wait until every process gets here (host side: e.g. until rank 0 has written a file)."""
        torch_dist.barrier(group=self.control)

    def any(self, flag: bool) -> bool:
        """True on every process when ``flag`` is true on any (a host-side collective: no GPU sync)."""
        t = torch.tensor([int(bool(flag))], dtype=torch.int64)
        torch_dist.all_reduce(t, op=torch_dist.ReduceOp.MAX, group=self.control)
        return bool(t[0])

    def gather_ragged_to_root(self, t: torch.Tensor, root: int = 0) -> list[torch.Tensor] | None:
        """Every process's CPU tensor ``t`` (same trailing shape and dtype, any number of rows), in rank
        order, on process ``root`` (None elsewhere), through the host-side group: padded to the largest
        row count for one gather, then cut."""
        t = t.detach().cpu().contiguous()
        counts = [int(c[0]) for c in self.gather_host(torch.tensor([t.shape[0]], dtype=torch.int64))]
        padded = torch.zeros((max(counts), *t.shape[1:]), dtype=t.dtype)
        padded[: t.shape[0]] = t
        parts = [torch.empty_like(padded) for _ in range(self.world)] if self.rank == root else None
        torch_dist.gather(padded, parts, dst=root, group=self.control)
        return None if parts is None else [p[:c] for p, c in zip(parts, counts)]

    def gather_host(self, t: torch.Tensor) -> list[torch.Tensor]:
        """Every process's CPU tensor ``t`` (same shape and dtype everywhere), in rank order, through the
        host-side group."""
        t = t.detach().cpu().contiguous()
        parts = [torch.empty_like(t) for _ in range(self.world)]
        torch_dist.all_gather(parts, t, group=self.control)
        return parts

    def gather(self, t: torch.Tensor) -> torch.Tensor:
        """Every process's ``t`` (same shape everywhere) concatenated along axis 0, in rank order."""
        parts = [torch.empty_like(t) for _ in range(self.world)]
        torch_dist.all_gather(parts, t.contiguous(), group=self.group)
        return torch.cat(parts)


def init(backend: str | None = None) -> Dist | None:
    """Join the process group that ``torchrun`` describes (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR,
    MASTER_PORT), or None when WORLD_SIZE is unset or 1 (a plain single-process run).

    Call it before any JAX or torch device work: for NCCL it narrows CUDA_VISIBLE_DEVICES to this
    process's GPU (LOCAL_RANK), so that JAX and torch both see it as their device 0. ``backend`` defaults
    to NCCL when a GPU is visible, else gloo."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None
    if not torch_dist.is_initialized():
        local = os.environ.get("LOCAL_RANK")
        if backend != "gloo" and local is not None:
            visible = os.environ.get("CUDA_VISIBLE_DEVICES")
            ids = visible.split(",") if visible else [str(i) for i in range(int(local) + 1)]
            if int(local) < len(ids):
                os.environ["CUDA_VISIBLE_DEVICES"] = ids[int(local)]
        # With a GPU: NCCL for CUDA tensors and gloo for CPU ones in the same group, so a learner that stays
        # on the CPU (JAX without a GPU, --device cpu) still works.
        backend = backend or ("cpu:gloo,cuda:nccl" if torch.cuda.is_available() else "gloo")
        torch_dist.init_process_group(backend)
    control = None if torch_dist.get_backend() == "gloo" else torch_dist.new_group(backend="gloo")
    return Dist(rank=torch_dist.get_rank(), world=torch_dist.get_world_size(), control=control)


def shard(num: int, dist: Dist | None) -> int:
    """This process's share of ``num`` states; an error unless W divides ``num``."""
    if dist is None:
        return num
    if num % dist.world:
        raise ValueError(f"num_states={num} must be divisible by the number of processes ({dist.world})")
    return num // dist.world


def gather_scores(log_prob: torch.Tensor, valid: torch.Tensor, allowed: torch.Tensor,
                  dist: Dist) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The global (W*n,) log_prob, valid and allowed from each process's (n,), in one all-gather."""
    packed = torch.stack([log_prob, valid.to(log_prob.dtype), allowed.to(log_prob.dtype)], 1)  # (n, 3)
    out = dist.gather(packed)
    return out[:, 0], out[:, 1] > 0, out[:, 2] > 0


def exchange_plan(idx: torch.Tensor, per_rank: int, dist: Dist) -> tuple[torch.Tensor, torch.Tensor]:
    """How the survivors travel, from the global draw list ``idx`` (N,) into the W*``per_rank``
    candidates (identical on every process, so nothing needs to be communicated to agree on it).

    Returns ``send`` (W*m,): the local candidate rows to put in each destination's m-row block (m = N/W;
    unused slots hold row 0), and ``recv`` (m,): where each of this process's survivors sits in the
    received (W*m,) buffer. Within a (destination, owner) block the rows follow the draw order."""
    w, n = dist.world, idx.shape[0]
    m = n // w
    owner = idx // per_rank
    local = idx % per_rank
    dest = torch.arange(n, device=idx.device) // m
    onehot = F.one_hot(owner, w).reshape(w, m, w)
    slot = (onehot.cumsum(1) - 1).reshape(n, w).gather(1, owner[:, None])[:, 0]  # rank within its block
    target = torch.where(owner == dist.rank, dest * m + slot, torch.full_like(slot, w * m))  # w*m: discarded
    send = torch.zeros(w * m + 1, dtype=idx.dtype, device=idx.device).scatter_(0, target, local)[:-1]
    mine = slice(dist.rank * m, (dist.rank + 1) * m)
    return send, owner[mine] * m + slot[mine]


def _exchange(rows: torch.Tensor, send: torch.Tensor, recv: torch.Tensor, dist: Dist) -> torch.Tensor:
    """(m, ...) rows of this process's survivors, from every owner's (per_rank, ...) ``rows``."""
    out_buf = rows[send].contiguous()
    in_buf = torch.empty_like(out_buf)
    torch_dist.all_to_all_single(in_buf, out_buf, group=dist.group)
    return in_buf[recv]


def take_global(tree: PyTree, idx: torch.Tensor, dist: Dist) -> PyTree:
    """This process's survivors (draws ``rank*m ... (rank+1)*m - 1`` of ``idx``) of a pytree of JAX
    arrays whose leaves have the local candidates on axis 0: JAX -> torch, one all-to-all per leaf,
    back to JAX."""
    leaves = bridge.to_torch(tree)
    per_rank = jax.tree_util.tree_leaves(leaves)[0].shape[0]
    send, recv = exchange_plan(idx, per_rank, dist)
    moved = jax.tree_util.tree_map(lambda t: _exchange(t, send, recv, dist), leaves)
    return bridge.to_jax(moved)


def my_draws(idx: torch.Tensor, dist: Dist) -> torch.Tensor:
    """This process's slice of the global draw list: draws ``rank*m ... (rank+1)*m - 1``."""
    m = idx.shape[0] // dist.world
    return idx[dist.rank * m : (dist.rank + 1) * m]


def gather_tree(tree: PyTree, dist: Dist, axis: int = 0) -> PyTree:
    """Every process's pytree of JAX arrays concatenated along ``axis`` in rank order (on every process)."""
    def one(t: torch.Tensor) -> torch.Tensor:
        return dist.gather(t.movedim(axis, 0)).movedim(0, axis)

    return bridge.to_jax(jax.tree_util.tree_map(one, bridge.to_torch(tree)))


def broadcast_module_(modules: list[torch.nn.Module], dist: Dist, src: int = 0) -> None:
    """Make the parameters and buffers of ``modules`` those of process ``src``, in place (one flattened
    broadcast per dtype)."""
    tensors = [t for m in modules for t in list(m.parameters()) + list(m.buffers())]
    for dtype in sorted({t.dtype for t in tensors}, key=str):
        group = [t for t in tensors if t.dtype == dtype]
        flat = dist.broadcast_(torch.cat([t.detach().reshape(-1) for t in group]), src)
        with torch.no_grad():
            for t, piece in zip(group, flat.split([t.numel() for t in group])):
                t.copy_(piece.view_as(t))


def parameters_agree(model: torch.nn.Module, dist: Dist) -> bool:
    """True on every process when the model's parameters and buffers are bit-identical on all of them."""
    flat = torch.cat([t.detach().reshape(-1).double() for t in list(model.parameters()) + list(model.buffers())])
    everyone = dist.gather(flat[None])
    return bool((everyone == everyone[0]).all())


def finish(dist: Dist) -> None:
    """Leave the process group (at the end of a command run under torchrun)."""
    torch_dist.destroy_process_group()
