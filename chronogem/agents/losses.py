"""SAC's three losses as pure functions of tensors (Haarnoja et al. 2018, with twin critics), so that each
can be checked against its closed form and the update (``SAC.update``, eager, compiled or captured in a
CUDA graph) is the optimiser steps around them. Shapes: (batch,) per-transition tensors, () temperatures.
"""

from __future__ import annotations

import torch
from torch import Tensor


def critic_target(reward: Tensor, terminated: Tensor, next_q1: Tensor, next_q2: Tensor, next_log_prob: Tensor,
                  alpha: Tensor, gamma: float) -> Tensor:
    """(batch,) r + gamma * (1 - terminated) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s')), a' ~ pi(s').
    Only termination stops bootstrapping (a time limit does not). No gradient flows through it: the caller
    computes its inputs without one."""
    soft_value = torch.minimum(next_q1, next_q2) - alpha * next_log_prob
    return reward + gamma * (~terminated).to(reward.dtype) * soft_value


def critic_loss(q1: Tensor, q2: Tensor, target: Tensor) -> Tensor:
    """() the twin critics' regression to the target: (mean (Q1 - y)^2 + mean (Q2 - y)^2) / 2."""
    return 0.5 * ((q1 - target) ** 2).mean() + 0.5 * ((q2 - target) ** 2).mean()


def actor_loss(log_prob: Tensor, q1: Tensor, q2: Tensor, alpha: Tensor) -> Tensor:
    """() mean of alpha * log pi(a|s) - min(Q1, Q2)(s, a) over fresh reparameterised actions a ~ pi(s)."""
    return (alpha * log_prob - torch.minimum(q1, q2)).mean()


def alpha_loss(log_alpha: Tensor, log_prob: Tensor, target_entropy: float) -> Tensor:
    """() -mean log(alpha) * (log pi(a|s) + target entropy): its gradient raises alpha while the policy's
    entropy (-log pi) is below the target, and lowers it above. ``log_prob`` carries no gradient."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


__all__ = ["actor_loss", "alpha_loss", "critic_loss", "critic_target"]
