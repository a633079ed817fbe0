"""Random Network Distillation (Burda et al. 2018) as an exploration baseline, optimised with the shared SAC.

The novelty of a state s is e(s) = mean_k (f_hat(z)_k - f(z)_k)^2, with z = clip((s - mu) / sigma, -5, 5)
the observation standardised by running statistics of the visited states, f a frozen randomly initialised
network and f_hat a predictor trained to imitate f on every visited state. The intrinsic reward of a
transition s -> s' is ``reward_scale * e(s') / sigma_e``, sigma_e the running standard deviation of the
novelty of the visited states, so the reward's scale depends neither on the env nor on how far the
predictor has come.

What differs from the paper, which trains PPO on-policy with separate episodic and intrinsic heads:

- the learner is the off-policy ``chronogem.agents.SAC``. The novelty of a state falls as the predictor
  learns it, so a reward stored at collection time goes stale in the replay buffer: every minibatch is
  relabelled with the current reward before the update (as SMM's reference implementation does for its
  density reward). Rewards computed at collection only feed the logged returns.
- the reward is divided by the running deviation of the reward itself, not of the discounted intrinsic
  return; the intrinsic reward is non-episodic as in the paper (SAC bootstraps through the time limit).

The dataset, as for every baseline, is the last states of N episodes of length T: after training, N envs
are reset and the final (stochastic) policy is rolled out for T steps in parallel. A deterministic policy
would send every episode from a fixed start to the same place, and the policy is an explorer, so it is
sampled. The run spends its training steps plus N * T for that rollout; with an interaction budget
(``rnd_goals(..., interactions=B)``) training gets B - N * T, rounded down to whole vectorised steps, and
``info["interactions"]`` is exactly what was simulated. At ``chronogem compare``'s budget K * N * T the
rollout is 1/K of it.

The training loop, the budget rule and the final rollout are shared with SMM (``chronogem.baselines.smm``):
both are a reward model behind ``chronogem.baselines.intrinsic.Bonus``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import torch
from torch import Tensor, nn

from chronogem import bridge, validate
from chronogem.agents import EnvTask, RunningNorm, SACConfig, mlp
from chronogem.baselines.intrinsic import BASELINE_SAC, masked_mean, run_intrinsic, save_baseline, training_steps
from chronogem.envs import Env, State


@dataclasses.dataclass(frozen=True)
class RNDConfig:
    """RND's settings. The defaults are for the bodies on a GPU; the budget normally comes from the caller
    (``interactions``), ``train_steps`` only when it does not."""

    num_states: int = 2**13
    """N: final states in the goal set (episodes of the final policy rolled out after training; >= 1). The
    default leaves room for the paper's 4096 training + 128 evaluation goals (chronogem.dataset.split)."""

    episode_length: int = 128
    """T: steps per episode (>= 1), in training (the time limit) and in the final rollout (ChronoGEM's
    horizon, so every method's goals lie T steps from the reset distribution)."""

    num_envs: int = 256
    """Environments stepped in parallel during training (one vectorised step = num_envs env steps; >= 1)."""

    train_steps: int = 2**21
    """Environment steps of training when no interaction budget is given (>= 0, rounded down to a multiple
    of ``num_envs``). With a budget, training gets what the final rollout leaves."""

    embedding_dim: int = 64
    """Output width of the target and predictor networks (>= 1)."""

    target_hidden: tuple[int, ...] = (128, 128)
    """Hidden widths of the frozen random target network."""

    predictor_hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the predictor (wider than the target, so it can match it where it has data)."""

    predictor_lr: float = 1e-4
    """Adam learning rate of the predictor (the paper's; >= 0, 0 freezes it)."""

    predictor_steps: int = 1
    """Adam steps of the predictor on each vectorised step's num_envs next observations (>= 0)."""

    obs_clip: float = 5.0
    """Standardised observations are clipped to [-obs_clip, obs_clip] before both networks (the paper: 5;
    > 0)."""

    reward_scale: float = 1.0
    """Intrinsic reward = reward_scale * novelty / running std of the novelty (>= 0; 0: no reward)."""

    sac: SACConfig = BASELINE_SAC
    """The policy learner. Its ``seed`` is not used: ``seed`` below seeds the whole run."""

    log_every: int = 2**16
    """Environment steps between two history records (the only host reads of the training loop; >= 1)."""

    seed: int = 0
    """Seed of torch (networks, exploration noise, minibatches) and of the JAX key (resets); >= 0."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_states", "episode_length", "num_envs", "embedding_dim", "log_every")
        validate.integer_at_least(self, 0, "train_steps", "predictor_steps", "seed")
        validate.widths(self, "target_hidden")
        validate.widths(self, "predictor_hidden")
        validate.at_least(self, 0.0, "predictor_lr", "reward_scale")
        validate.positive(self, "obs_clip")
        validate.instance(self, "sac", SACConfig)


# --------------------------------------------------------------------------------------------------------
# The reward model
# --------------------------------------------------------------------------------------------------------


def prediction_error(predictor: nn.Module, target: nn.Module, z: Tensor) -> Tensor:
    """(n,) mean squared difference of the two embeddings of standardised observations z (n, obs_dim)."""
    return ((predictor(z) - target(z)) ** 2).mean(-1)


def scaled_reward(novelty: Tensor, novelty_var: Tensor, scale: float, eps: float = 1e-8) -> Tensor:
    """(n,) novelty (n,) divided by its running standard deviation sqrt(novelty_var) (a 0-d or (1,) tensor),
    times ``scale``."""
    return scale * novelty * torch.rsqrt(novelty_var.to(novelty.dtype) + eps).reshape(())


class RND(nn.Module):
    """The RND reward model: observation normaliser, frozen target, predictor and its Adam, and the running
    statistics of the novelty of the visited states."""

    def __init__(self, obs_dim: int, config: RNDConfig = RNDConfig(), device: torch.device | str | None = None):
        super().__init__()
        self.config = config
        self.obs_norm = RunningNorm(obs_dim, clip=config.obs_clip)
        # Only its variance is used: the reward is divided by the deviation, never shifted by the mean.
        self.novelty_norm = RunningNorm(1, clip=math.inf)
        self.target = mlp(obs_dim, config.target_hidden, config.embedding_dim).requires_grad_(False)
        self.predictor = mlp(obs_dim, config.predictor_hidden, config.embedding_dim)
        self.to(device)
        self.optimizer = torch.optim.Adam(self.predictor.parameters(), lr=config.predictor_lr)

    def novelty(self, obs: Tensor) -> Tensor:
        """(n,) prediction error e(s) of raw observations (n, obs_dim), differentiable in the predictor."""
        return prediction_error(self.predictor, self.target, self.obs_norm(obs))

    @torch.no_grad()
    def reward(self, next_obs: Tensor) -> Tensor:
        return scaled_reward(self.novelty(next_obs), self.novelty_norm.var, self.config.reward_scale)

    def update(self, next_obs: Tensor, keep: Tensor) -> dict[str, Tensor]:
        """Advance the observation statistics, then the novelty statistics with these states' novelty
        (under the advanced observation statistics, before the predictor learns them), then
        ``predictor_steps`` Adam steps on them."""
        self.obs_norm.update(next_obs, keep)
        with torch.no_grad():
            novelty = self.novelty(next_obs)
        self.novelty_norm.update(novelty[:, None], keep)
        loss = masked_mean(novelty, keep)
        for _ in range(self.config.predictor_steps):
            loss = masked_mean(self.novelty(next_obs), keep)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
        return {"novelty": masked_mean(novelty, keep), "predictor_loss": loss.detach()}


# --------------------------------------------------------------------------------------------------------
# The baseline
# --------------------------------------------------------------------------------------------------------


def rnd_goals(env: Env, config: RNDConfig = RNDConfig(), interactions: int | None = None,
              progress: bool = True) -> tuple[State, dict[str, Any]]:
    """Run the baseline: SAC on the RND reward for the training budget (``config.train_steps``, or
    ``interactions`` minus the final rollout's N * T; see ``training_steps``), then the N =
    ``config.num_states`` final states of the trained stochastic policy's episodes of T =
    ``config.episode_length`` steps. Returns them (a batched State, for ``save_rnd``) and ``info``:
    num_states, horizon, interactions (every env step taken: training + N * T), train_steps,
    rollout_steps, updates, diverged_final, the final states' intrinsic reward (``final_reward_mean``,
    ``_std``, ``_min``, ``_max``), the training history and wall_s (compilation included)."""
    steps = training_steps(config.num_states, config.episode_length, config.num_envs, config.train_steps,
                           interactions)
    device = bridge.learner_device()
    torch.manual_seed(config.seed)
    bonus = RND(env.obs_dim, config, device)
    state, _, info, _ = run_intrinsic(
        EnvTask(env, lambda obs, action, next_obs: bonus.reward(next_obs)), bonus, config.sac,
        num_states=config.num_states, episode_length=config.episode_length, num_envs=config.num_envs,
        train_steps=steps, seed=config.seed, device=device, progress=progress, log_every=config.log_every,
        desc=f"RND {env.name}")
    return state, info


def save_rnd(path: str, env_name: str, state: State, config: RNDConfig, info: dict[str, Any],
             env_overrides: dict | None = None, extra: dict | None = None) -> None:
    """Write ``rnd_goals``' final states as a goal dataset (method "rnd"; see ``save_baseline``)."""
    save_baseline(path, "rnd", env_name, state, config, info, env_overrides, extra)
