"""Stepping a batch of JAX envs with a torch policy: the one hand-over every rollout makes.

The collector, RND's and SMM's final rollouts and the imitation study's demonstrations and pursuits all
step a batch of states with actions computed by torch. ``step_with`` is that hand-over (the action
detached, float32 and contiguous, given to JAX on the batch's placement); ``policy_rollout`` repeats it.
"""

from __future__ import annotations

from typing import Any, Callable, Iterator

import jax
import torch
from torch import Tensor

from chronogem import bridge

Step = Callable[[Any, jax.Array], Any]  # (carry, action as a JAX array) -> next carry; usually jitted


def as_action(action: Tensor) -> Tensor:
    """A policy's output as an env step takes it: detached, float32, contiguous (DLPack hands memory over
    as it lies, and a non-contiguous tensor would be copied anyway)."""
    return action.detach().to(torch.float32).contiguous()


def step_with(step: Step, carry: Any, action: Tensor, placement: jax.sharding.Sharding | None = None) -> Any:
    """``step(carry, action)`` with the torch ``action`` (num, action_dim) handed to JAX on ``placement``
    (``bridge.to_jax``; default: where the tensor lies)."""
    return step(carry, bridge.to_jax(as_action(action), placement))


def policy_rollout(step: Step, carry: Any, act: Callable[[Any], Tensor], steps: int,
                   placement: jax.sharding.Sharding | None = None) -> Iterator[tuple[Any, Tensor, Any]]:
    """Step ``carry`` ``steps`` times, each with ``act(carry)``'s action (torch); yields ``(carry, action,
    next)`` per step (the action as handed over). Lazy: ``act`` is called when the next step is asked
    for, so what it reads may change in the caller's loop body (the goal being pursued)."""
    if steps < 0:
        raise ValueError(f"policy_rollout: steps must be >= 0, got {steps}")
    for _ in range(steps):
        action = as_action(act(carry))
        nxt = step_with(step, carry, action, placement)
        yield carry, action, nxt
        carry = nxt


__all__ = ["Step", "as_action", "policy_rollout", "step_with"]
