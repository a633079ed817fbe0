"""The success-threshold curriculum of C3PO (Algorithm 2), held as device tensors.

After each rollout the paper updates a running success rate with the episode's outcome S and, when the rate
exceeds 0.9, anneals eps <- 0.99 * eps. With thousands of parallel actors many episodes finish at each
vectorised step, so the update here is vectorised:

- The running rate is an exponential moving average over finished episodes with weight ``1 / window`` per
  episode. The k episodes finishing in one step are exchangeable (no order among them), so they enter at
  once: rate <- (1 - a)^k * rate + (1 - (1 - a)^k) * mean(S over the k), which is exactly k single-episode
  updates when the k outcomes are equal, and never depends on an arbitrary order otherwise. The rate
  starts at 0 (Algorithm 2), so the first anneal needs about ``window * ln 10`` episodes.
- The anneal fires at most once per step (once per call to ``update``), when at least one episode finished
  and the updated rate is above the threshold. Per-episode annealing would multiply eps by 0.99^k for the
  k (up to thousands) episodes of one step, before the policy has seen the new threshold once.

Everything stays on the device: no host synchronisation, so the training loop never waits on it. ``eps``
is updated in place, so a task holding the same tensor (``GoalTask.eps``) rewards with the new value.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor


def curriculum_step(rate: Tensor, eps: Tensor, success: Tensor, finished: Tensor, alpha: float,
                    threshold: float, multiplier: float) -> tuple[Tensor, Tensor, Tensor]:
    """One vectorised update (module docstring): new rate (), new eps (), and whether it annealed ()
    bool, from the current rate and eps (0-d tensors) and the step's outcomes ``success`` and ``finished``
    (num,) bool (success counts only where finished)."""
    k = finished.sum().to(rate.dtype)
    wins = (success & finished).sum().to(rate.dtype)
    return curriculum_step_counts(rate, eps, k, wins, alpha, threshold, multiplier)


def curriculum_step_counts(rate: Tensor, eps: Tensor, k: Tensor, wins: Tensor, alpha: float, threshold: float,
                           multiplier: float) -> tuple[Tensor, Tensor, Tensor]:
    """``curriculum_step`` from the step's counts: ``k`` finished episodes, ``wins`` of them successful
    (0-d tensors of ``rate``'s dtype; summed over processes in a distributed run)."""
    keep = (1.0 - alpha) ** k  # k = 0: keep = 1, nothing changes
    new_rate = keep * rate + (1.0 - keep) * (wins / k.clamp(min=1.0))
    anneal = (k > 0) & (new_rate > threshold)
    new_eps = torch.where(anneal, eps * multiplier, eps)
    return new_rate, new_eps, anneal


class Curriculum:
    """eps, the running success rate and counters as 0-d device tensors, updated in place."""

    def __init__(self, initial_eps: float, threshold: float = 0.9, multiplier: float = 0.99, window: float = 1024.0,
                 device: torch.device | str | None = None):
        if not initial_eps > 0 or not 0 < multiplier <= 1 or not window >= 1:
            raise ValueError(f"Curriculum: need initial_eps > 0, 0 < multiplier <= 1 and window >= 1, got "
                             f"{initial_eps}, {multiplier}, {window}")
        self.threshold = float(threshold)
        self.multiplier = float(multiplier)
        self.alpha = 1.0 / float(window)
        f32 = dict(dtype=torch.float32, device=device)
        self.eps = torch.tensor(float(initial_eps), **f32)
        """() the success threshold on the squared distance; annealed in place."""
        self.rate = torch.zeros((), **f32)
        """() running success rate over finished episodes."""
        self.anneals = torch.zeros((), dtype=torch.int64, device=device)
        """() how often eps was annealed."""
        self.episodes = torch.zeros((), dtype=torch.int64, device=device)
        """() finished episodes seen."""
        self.successes = torch.zeros((), dtype=torch.int64, device=device)
        """() successful episodes seen."""

    @torch.no_grad()
    def update(self, success: Tensor, finished: Tensor, reduce: Callable[[Tensor], Tensor] | None = None) -> None:
        """Fold one step's finished episodes in: ``success`` and ``finished`` (num,) bool, e.g. the
        Collector's ``terminated`` (success is the only termination) and ``episode_done``. With ``reduce``
        (a sum over processes, ``Dist.sum``) the counts are global, so the rate and eps stay identical on
        every process."""
        counts = torch.stack([finished.sum(), (success & finished).sum()]).to(self.rate.dtype)
        if reduce is not None:
            counts = reduce(counts)
        k, wins = counts[0], counts[1]
        rate, eps, anneal = curriculum_step_counts(self.rate, self.eps, k, wins, self.alpha, self.threshold,
                                                   self.multiplier)
        self.rate.copy_(rate)
        self.eps.copy_(eps)
        self.anneals += anneal.to(torch.int64)
        self.episodes += k.round().to(torch.int64)
        self.successes += wins.round().to(torch.int64)

    def state_dict(self) -> dict[str, Tensor]:
        return {name: getattr(self, name).detach().cpu().clone() for name in ("eps", "rate", "anneals", "episodes",
                                                                            "successes")}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        for name, value in state.items():
            getattr(self, name).copy_(value.to(getattr(self, name).device))
