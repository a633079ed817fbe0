"""The replay buffer: a ring of transitions in preallocated device tensors, written and sampled without
host synchronisation."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


class ReplayBuffer:
    """A ring buffer of transitions in preallocated tensors on one device.

    ``add`` takes a whole batch at once and an optional ``keep`` mask. Kept rows are packed contiguously at
    the write pointer (their slots come from a prefix sum over ``keep``) and dropped rows are all written to
    one extra sink row past the end, so the stored transitions always fill slots [0, size) and ``sample``
    draws uniformly from exactly those. The pointer and the size are device tensors: neither ``add`` nor
    ``sample`` synchronises with the host. ``sample`` on an empty buffer returns zeros (the training loop
    waits for ``learning_starts`` first).
    """

    FIELDS = ("obs", "action", "reward", "next_obs", "terminated")

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, device: torch.device | str | None = None):
        if capacity < 1:
            raise ValueError(f"ReplayBuffer: capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        rows = self.capacity + 1  # the last row is the sink for dropped transitions
        f32 = dict(dtype=torch.float32, device=self.device)
        self.obs = torch.zeros(rows, obs_dim, **f32)
        self.action = torch.zeros(rows, action_dim, **f32)
        self.reward = torch.zeros(rows, **f32)
        self.next_obs = torch.zeros(rows, obs_dim, **f32)
        self.terminated = torch.zeros(rows, dtype=torch.bool, device=self.device)
        self._written = torch.zeros((), dtype=torch.int64, device=self.device)  # kept transitions ever
        self.offered = 0
        """Transitions passed to ``add`` so far, kept or not: a host-side upper bound on the size."""

    def size(self) -> Tensor:
        """() int64 tensor: how many transitions are stored (reading it on the host synchronises)."""
        return torch.clamp(self._written, max=self.capacity)

    def add(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor, terminated: Tensor,
            keep: Tensor | None = None) -> None:
        """Store a batch of n transitions: obs (n, obs_dim), action (n, action_dim), reward (n,), next_obs
        (n, obs_dim), terminated (n,) bool; only the rows where ``keep`` (n,) bool is true, if given."""
        n = obs.shape[0]
        if n > self.capacity:
            raise ValueError(f"ReplayBuffer.add: a batch of {n} transitions exceeds the capacity {self.capacity}")
        if keep is None:
            slot = (self._written + torch.arange(n, device=self.device)) % self.capacity
            added: Tensor | int = n
        else:
            keep = keep.to(device=self.device, dtype=torch.bool)
            rank = torch.cumsum(keep.to(torch.int64), 0)  # 1-based rank of each kept row
            slot = torch.where(keep, (self._written + rank - 1) % self.capacity, self.capacity)
            added = rank[-1]
        values = (obs, action, reward, next_obs, terminated)
        for name, value in zip(self.FIELDS, values):
            store = getattr(self, name)
            store.index_copy_(0, slot, value.to(device=self.device, dtype=store.dtype).reshape(n, *store.shape[1:]))
        self._written += added
        self.offered += n

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """``batch_size`` stored transitions drawn uniformly with replacement, as a dict of tensors keyed
        by ``FIELDS``."""
        u = torch.rand(batch_size, generator=generator, device=self.device, dtype=torch.float64)
        idx = (u * self.size()).to(torch.int64)  # u < 1, so idx < size
        return {name: getattr(self, name)[idx] for name in self.FIELDS}

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions (slots [0, size), as CPU tensors), the write counter and ``offered``, so
        that a restored buffer samples and overwrites exactly as this one would. Reads the size back from
        the device: call it at checkpoint time, not inside the loop."""
        n = int(self.size())
        out: dict[str, Any] = {name: getattr(self, name)[:n].cpu().clone() for name in self.FIELDS}
        out.update(capacity=self.capacity, written=self._written.cpu().clone(), offered=self.offered)
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` saved into this buffer (same capacity and widths)."""
        if state["capacity"] != self.capacity:
            raise ValueError(f"ReplayBuffer.load_state_dict: saved capacity {state['capacity']}, this buffer "
                             f"holds {self.capacity}")
        for name in self.FIELDS:
            store, saved = getattr(self, name), state[name]
            if saved.shape[1:] != store.shape[1:] or saved.shape[0] > self.capacity:
                raise ValueError(f"ReplayBuffer.load_state_dict: {name} has shape {tuple(saved.shape)}, this "
                                 f"buffer stores {tuple(store.shape[1:])} per row")
            store[: saved.shape[0]].copy_(saved.to(device=self.device, dtype=store.dtype))
        self._written.copy_(state["written"].to(self.device))
        self.offered = int(state["offered"])

    @classmethod
    def oldest_first(cls, state: dict[str, Any]) -> dict[str, Tensor]:
        """The transitions of a ``state_dict`` from the oldest to the newest, by ``FIELDS``: a ring that
        wrapped starts at its write position."""
        written, capacity = int(state["written"]), int(state["capacity"])
        shift = written % capacity if written > capacity else 0
        return {name: state[name].roll(-shift, 0) for name in cls.FIELDS}

    @classmethod
    def written_in_order(cls, transitions: dict[str, Tensor], capacity: int, offered: int) -> dict[str, Any]:
        """The ``state_dict`` of a buffer of ``capacity`` that was given exactly ``transitions`` (by
        ``FIELDS``, oldest first, at most ``capacity`` of them), ``offered`` counting dropped ones too."""
        n = transitions["obs"].shape[0]
        if n > capacity:
            raise ValueError(f"{n} transitions do not fit a replay buffer of capacity {capacity}")
        return {**{name: transitions[name] for name in cls.FIELDS}, "capacity": int(capacity),
                "written": torch.tensor(n, dtype=torch.int64), "offered": int(offered)}

