"""JAX <-> torch through DLPack, without copies when both sides sit on the same device.

``to_torch`` and ``to_jax`` take an array or any pytree of arrays. Both directions are stream-safe on the
GPU: the consumer hands its stream to the producer's ``__dlpack__``, which orders the hand-over after the
producer's pending work (torch inserts an event wait for JAX; JAX waits for the torch stream's work), so no
host synchronisation or copy through host memory happens.

``to_host`` and ``from_host`` are the copies through host memory that checkpoints and files need (a JAX,
numpy or torch array to a CPU tensor; a CPU tensor to a JAX array on JAX's device), and ``key_to_torch`` /
``key_from_torch`` carry a JAX random key through a torch checkpoint.

Caveats that follow from sharing memory: a torch tensor obtained from a JAX array aliases an immutable
JAX buffer, so write to it only if no JAX value is used afterwards; a JAX array obtained from torch must
not be donated to a jitted function while torch still uses the tensor. Non-contiguous torch tensors are
made contiguous first (one copy, unavoidable since XLA buffers are dense row-major), and 64-bit tensors
are narrowed to 32 bits by JAX unless ``jax_enable_x64`` is on (a copy too).

A JAX array split over several devices (a batch of envs sharded over the CPU's cores,
``chronogem.envs.batch_placement``) has no single buffer to share: ``to_torch`` gathers it onto its first
device first (one copy), and ``to_jax(tree, placement)`` puts torch's tensors where the batch lives (one
copy when that is more than one device).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import torch

PyTree = Any


def _array_to_torch(x: Any) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    if not isinstance(x, jax.Array):
        x = jnp.asarray(x)
    if len(x.sharding.device_set) > 1:
        x = jax.device_put(x, min(x.sharding.device_set, key=lambda d: d.id))
    return torch.from_dlpack(x)


def _tensor_to_jax(t: Any) -> jax.Array:
    if isinstance(t, jax.Array):
        return t
    if not isinstance(t, torch.Tensor):
        t = torch.as_tensor(t)
    if t.requires_grad:
        t = t.detach()
    if not t.is_contiguous():
        t = t.contiguous()
    return jax.dlpack.from_dlpack(t)


def learner_device(device: torch.device | str | None = None) -> torch.device:
    """Where torch learns: ``device`` if given (an error naming it when torch cannot use it), else the GPU
    when JAX simulates on one (DLPack then shares the memory), else the CPU."""
    if device is None:
        on_gpu = jax.devices()[0].platform == "gpu" and torch.cuda.is_available()
        return torch.device("cuda" if on_gpu else "cpu")
    try:
        chosen = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"device {device!r} is not a torch device ({err})") from None
    if chosen.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r}: this torch build sees no CUDA GPU")
    if chosen.type == "cuda" and chosen.index is not None and chosen.index >= torch.cuda.device_count():
        raise ValueError(f"device {str(device)!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    if chosen.type not in ("cpu", "cuda"):
        raise ValueError(f"device {str(device)!r}: only cpu and cuda devices are supported")
    return chosen


def to_torch(tree: PyTree) -> PyTree:
    """Every JAX array leaf of ``tree`` as a torch tensor on the same device, sharing its memory."""
    return jax.tree_util.tree_map(_array_to_torch, tree)


def to_jax(tree: PyTree, placement: jax.sharding.Sharding | None = None) -> PyTree:
    """Every torch tensor leaf of ``tree`` as a JAX array on the same device, sharing its memory
    (after a copy only for non-contiguous tensors); with ``placement`` (a batch's sharding), put there
    where it is not already (several devices, or a tensor on another device than the placement's one, as
    a CPU learner's actions for envs on a GPU), which copies."""
    out = jax.tree_util.tree_map(_tensor_to_jax, tree, is_leaf=lambda x: isinstance(x, torch.Tensor))
    if placement is not None and any(len(placement.device_set) > 1 or leaf.devices() != placement.device_set
                                     for leaf in jax.tree_util.tree_leaves(out) if isinstance(leaf, jax.Array)):
        out = jax.device_put(out, placement)
    return out


def to_host(x: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
    """A CPU torch tensor holding a copy of ``x`` (a JAX array, numpy array, torch tensor or nested
    list), in ``dtype`` if given. The copy is writable (numpy views of JAX arrays are not)."""
    if isinstance(x, torch.Tensor):
        t = x.detach().cpu()
    else:
        t = torch.from_numpy(np.array(x))
    return t.to(dtype) if dtype is not None else t


def from_host(t: Any, dtype: Any = None) -> jax.Array:
    """A JAX array on JAX's default device from a CPU tensor (or numpy array), in ``dtype`` if given."""
    a = t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)
    return jax.device_put(jnp.asarray(a, dtype=dtype), jax.devices()[0])


def key_to_torch(key: jax.Array) -> tuple[torch.Tensor, bool]:
    """A JAX random key as an int64 CPU tensor of its raw data, and whether it was a typed key."""
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    return torch.from_numpy(np.array(jax.random.key_data(key) if typed else key).astype(np.int64)), typed


def key_from_torch(data: torch.Tensor, typed: bool) -> jax.Array:
    """The JAX random key ``key_to_torch`` saved."""
    raw = jnp.asarray(data.cpu().numpy().astype(np.uint32))
    return jax.random.wrap_key_data(raw) if typed else raw
