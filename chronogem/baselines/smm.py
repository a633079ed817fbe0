"""State Marginal Matching (Lee et al. 2019) towards a uniform target, the paper's entropy-maximising
baseline, optimised with the shared SAC.

SMM rewards the policy for visiting states that its own state marginal q under-covers relative to a
target p*: r(s) = log p*(s) - log q(s). The target here is uniform, a constant log p* = -b, so the
reward is ``reward_scale * (-log q(s') - b)``: a policy maximising it maximises the entropy of its state
marginal. q is a ``chronogem.density`` model (by default a small Gaussian mixture) fitted online, a few
Adam steps per vectorised step, on the most recent visited states, kept on the device in a FIFO of
``fifo_episodes`` episodes of every env; it therefore tracks the current policy's marginal, as SMM's
fictitious play does, rather than the whole history of the replay buffer. The constant b changes no
optimal policy; it is taken as a running estimate of the marginal's entropy, so the reward is centred and
the critic's targets stay small while the entropy grows (``center_decay``).

With ``num_skills`` = M > 1, the mixture version: each episode draws a skill z uniformly, the policy sees
its one-hot code appended to the observation, q_z is one density model per skill fitted on that skill's
states, and a discriminator d(z | s) (an MLP on standardised states, cross-entropy) is trained alongside.
The reward follows the paper's decomposition of the marginal's entropy H[s] = H[s | z] + H[z] - H[z | s]:

    r_z(s') = reward_scale * (-log q_z(s') + log d(z | s') - log p(z) - b),    p(z) = 1 / M,

so skills are pushed to spread individually and to be told apart. M = 1 is the single-component SMM
(d and p(z) drop out). Historical averaging, as in the paper: SMM's policy is the uniform mixture of the
policies of its training, so the goal set's episodes are rolled out by ``policies_averaged`` snapshots
taken at evenly spaced points of training (the last at its end), about N / S episodes each. What is not
implemented: a learned or updated p(z).

The density's reward changes as q is refitted, so every SAC minibatch is relabelled with the current
reward; training loop, budget rule and final rollout are RND's (``chronogem.baselines.rnd``): the goal set
is the last states of N episodes of T steps of those stochastic policies (skills drawn uniformly), and
``info["interactions"]`` counts training plus that rollout's N * T.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from chronogem import bridge, density, validate
from chronogem.agents import EnvTask, RunningNorm, SACConfig, Task, mlp
from chronogem.baselines.intrinsic import (
    BASELINE_SAC,
    run_intrinsic,
    save_baseline,
    training_steps,
)
from chronogem.envs import Env, State


@dataclasses.dataclass(frozen=True)
class SMMConfig:
    """SMM's settings. The defaults are for the bodies on a GPU; the budget normally comes from the caller
    (``interactions``), ``train_steps`` only when it does not."""

    num_states: int = 2**13
    """N: final states in the goal set (episodes of the final policy rolled out after training; >= 1)."""

    episode_length: int = 128
    """T: steps per episode (>= 1), in training (the time limit) and in the final rollout."""

    num_envs: int = 256
    """Environments stepped in parallel during training (one vectorised step = num_envs env steps; >= 1)."""

    train_steps: int = 2**21
    """Environment steps of training when no interaction budget is given (>= 0, rounded down to a multiple
    of ``num_envs``). With a budget, training gets what the final rollout leaves."""

    density: str = "mixture"
    """Density model of the visited states (chronogem.density.NAMES). A full-covariance mixture is cheap
    to refit every step and multimodal enough for a policy's marginal; "nsf" is sharper but slower."""

    density_hparams: tuple[tuple[str, object], ...] = (("num_mixtures", 16), ("lr", 1e-3))
    """Hyperparameters of the density model, as (name, value) pairs checked against its config."""

    density_batch_size: int = 256
    """Rows of the FIFO per density Adam step (>= 1)."""

    density_steps: int = 1
    """Density Adam steps per vectorised step (per skill model; >= 0)."""

    fifo_episodes: int = 4
    """The density is fitted (and standardised) on the most recent fifo_episodes * num_envs *
    episode_length visited states: this many episodes of every env. The envs' episodes run in lockstep,
    so a FIFO shorter than one episode of every env would hold only some of the episode's time steps and
    bias q towards them; longer, q lags further behind the policy. At least 1."""

    reward_scale: float = 1.0
    """Multiplies the whole reward (>= 0)."""

    center_decay: float | None = 0.99
    """Centre the reward: subtract b, an exponential moving average (this decay per density step, in
    [0, 1)) of the
    density's minibatch NLL on the FIFO, i.e. of the marginal's entropy estimate E[-log q]. That is the
    uniform target's log-volume chosen as the current entropy: a shift, which changes no optimal policy
    of a task without termination, but keeps SAC's critic targets near zero while the entropy grows
    (uncentred on the maze, -log q is about 10 per step and the critic's Q passed 100 within 30k steps).
    None: no centring (b = 0)."""

    num_skills: int = 1
    """M: latent skills (>= 1); 1 is single-component SMM, M > 1 the mixture version with a discriminator."""

    discriminator_hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the skill discriminator d(z | s) (used only when num_skills > 1)."""

    discriminator_lr: float = 1e-3
    """Adam learning rate of the discriminator (>= 0)."""

    policies_averaged: int = 8
    """Historical averaging: the final rollout's episodes are dealt evenly to this many policies taken at
    evenly spaced points of training, the last one at its end (the SMM paper's mixture of past policies);
    1: the final policy alone. At least 1."""

    sac: SACConfig = BASELINE_SAC
    """The policy learner. Its ``seed`` is not used: ``seed`` below seeds the whole run."""

    log_every: int = 2**16
    """Environment steps between two history records (the only host reads of the training loop; >= 1)."""

    seed: int = 0
    """Seed of torch (models, exploration noise, minibatches) and of the JAX key (resets, skills); >= 0."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_states", "episode_length", "num_envs", "density_batch_size",
                                  "fifo_episodes", "num_skills", "policies_averaged", "log_every")
        validate.integer_at_least(self, 0, "train_steps", "density_steps", "seed")
        validate.at_least(self, 0.0, "reward_scale", "discriminator_lr")
        if self.center_decay is not None:
            validate.in_interval(self, "center_decay", 0.0, 1.0, closed_high=False)
        validate.widths(self, "discriminator_hidden")
        validate.instance(self, "sac", SACConfig)
        density.check_fields(self, "density", "density_hparams")


# --------------------------------------------------------------------------------------------------------
# Skills as part of the task
# --------------------------------------------------------------------------------------------------------


class SkillTask:
    """An env whose episodes each carry a skill z drawn uniformly from M at reset; the policy observes the
    env observation with z's one-hot code appended. The state is {"env": State, "skill": (num,) int32}, so
    the collector's resets draw a fresh skill per episode. Rewards come from the training loop (relabelled),
    so ``reward`` only serves the logged returns."""

    def __init__(self, env: Env, num_skills: int, reward_fn: Any):
        if num_skills < 2:
            raise ValueError(f"SkillTask needs num_skills >= 2, got {num_skills} (use EnvTask for one)")
        self.env = env
        self.num_skills = num_skills
        self.reward_fn = reward_fn
        self.obs_dim = env.obs_dim + num_skills
        self.action_dim = env.action_dim
        self.action_low = np.asarray(env.action_low, np.float32)
        self.action_high = np.asarray(env.action_high, np.float32)

    def reset(self, key: jax.Array, num: int) -> dict[str, Any]:
        key_env, key_skill = jax.random.split(key)
        skill = jax.random.randint(key_skill, (num,), 0, self.num_skills, jnp.int32)
        return {"env": self.env.reset(key_env, num), "skill": skill}

    def step(self, state: dict[str, Any], action: jax.Array) -> dict[str, Any]:
        return {"env": self.env.step(state["env"], action), "skill": state["skill"]}

    def observe(self, state: dict[str, Any]) -> jax.Array:
        code = jax.nn.one_hot(state["skill"], self.num_skills, dtype=jnp.float32)
        return jnp.concatenate([self.env.observe(state["env"]), code], axis=1)

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        r = self.reward_fn(obs, action, next_obs)
        return r, torch.zeros(r.shape, dtype=torch.bool, device=r.device)


# --------------------------------------------------------------------------------------------------------
# The reward model
# --------------------------------------------------------------------------------------------------------


def smm_reward(log_q: Tensor, log_d: Tensor, num_skills: int, scale: float, baseline: Tensor | float = 0.0) -> Tensor:
    """(n,) scale * (-log q_z(s) + log d(z | s) - log p(z) - baseline) with p(z) = 1 / num_skills, from
    log q_z(s) (n,) and log d(z | s) (n,) of each row's own skill (log_d is 0 for a single skill)."""
    return scale * (-log_q + log_d + math.log(num_skills) - baseline)


class StateFIFO:
    """The most recent ``capacity`` visited states on the device, with their skill and a validity flag
    (false for never-written slots and diverged states). Batches of a fixed size are written at a host-side
    pointer (the batch size never changes, so no device value is read back)."""

    def __init__(self, capacity: int, dim: int, device: torch.device | str | None = None):
        if capacity < 1:
            raise ValueError(f"StateFIFO: capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs = torch.zeros(capacity, dim, device=device)  # (capacity, dim)
        self.skill = torch.zeros(capacity, dtype=torch.int64, device=device)  # (capacity,)
        self.valid = torch.zeros(capacity, dtype=torch.bool, device=device)  # (capacity,)
        self.filled = 0
        """Slots written at least once (host int): rows [0, filled) are the candidates for sampling."""
        self._next = 0

    def add(self, obs: Tensor, skill: Tensor, keep: Tensor) -> None:
        """Write n rows: obs (n, dim), skill (n,), keep (n,) bool; the oldest are overwritten."""
        n = obs.shape[0]
        if n > self.capacity:
            raise ValueError(f"StateFIFO.add: {n} rows exceed the capacity {self.capacity}")
        slot = (self._next + torch.arange(n, device=self.obs.device)) % self.capacity
        self.obs.index_copy_(0, slot, obs.to(self.obs.dtype))
        self.skill.index_copy_(0, slot, skill.to(torch.int64))
        self.valid.index_copy_(0, slot, keep.to(torch.bool))
        self._next = (self._next + n) % self.capacity
        self.filled = min(self.capacity, self.filled + n)

    def sample(self, n: int) -> tuple[Tensor, Tensor, Tensor]:
        """n rows drawn uniformly with replacement from the written slots (torch's global generator):
        obs (n, dim), skill (n,), valid (n,)."""
        idx = torch.randint(0, max(self.filled, 1), (n,), device=self.obs.device)
        return self.obs[idx], self.skill[idx], self.valid[idx]


class SMM(nn.Module):
    """The SMM reward model: one density per skill, the FIFO they are fitted on and, with several skills,
    the discriminator and its observation normaliser. ``reward`` and ``update`` take policy observations
    (the env observation, then the skill's one-hot code when M > 1)."""

    def __init__(self, obs_dim: int, config: SMMConfig = SMMConfig(), device: torch.device | str | None = None):
        super().__init__()
        m = config.num_skills
        self.config = config
        self.obs_dim = obs_dim  # of the env; policy observations have num_skills more columns when m > 1
        self.num_skills = m
        self.densities = nn.ModuleList(density.make(config.density, obs_dim, **dict(config.density_hparams))
                                       for _ in range(m))
        if m > 1:
            self.obs_norm = RunningNorm(obs_dim)
            self.discriminator = mlp(obs_dim, config.discriminator_hidden, m)
        self.to(device)
        self.density_optimizers = [density.make_optimizer(q) for q in self.densities]
        if m > 1:
            self.discriminator_optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=config.discriminator_lr)
        self.fifo = StateFIFO(config.fifo_episodes * config.num_envs * config.episode_length, obs_dim, device)
        self.baseline = torch.zeros((), device=device)
        """() b, the reward's centre (see ``SMMConfig.center_decay``)."""
        self._density_steps = 0

    def split(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Policy observations (n, obs_dim [+ M]) -> env observations (n, obs_dim) and skills (n,) int64."""
        s = obs[:, :self.obs_dim]
        if self.num_skills == 1:
            return s, torch.zeros(obs.shape[0], dtype=torch.int64, device=obs.device)
        return s, obs[:, self.obs_dim:].argmax(-1)

    def log_q(self, s: Tensor, skill: Tensor) -> Tensor:
        """(n,) log q_z(s) of env observations s (n, obs_dim) under their own skill's density (n,)."""
        if self.num_skills == 1:
            return self.densities[0].log_prob(s, check_finite=False)  # inside the (captured) update
        every = torch.stack([q.log_prob(s, check_finite=False) for q in self.densities], -1)  # (n, M)
        return every.gather(1, skill[:, None])[:, 0]

    def log_d(self, s: Tensor, skill: Tensor) -> Tensor:
        """(n,) log d(z | s) of each row's own skill (0 for a single skill), differentiable."""
        if self.num_skills == 1:
            return torch.zeros(s.shape[0], dtype=s.dtype, device=s.device)
        logits = self.discriminator(self.obs_norm(s))  # (n, M)
        return F.log_softmax(logits, -1).gather(1, skill[:, None])[:, 0]

    @torch.no_grad()
    def reward(self, next_obs: Tensor) -> Tensor:
        s, skill = self.split(next_obs)
        return smm_reward(self.log_q(s, skill), self.log_d(s, skill), self.num_skills, self.config.reward_scale,
                          self.baseline)

    def update(self, next_obs: Tensor, keep: Tensor) -> dict[str, Tensor]:
        """Push the batch into the FIFO, restandardise every density on its skill's FIFO rows, then
        ``density_steps`` Adam steps of each density (and of the discriminator) on FIFO minibatches."""
        cfg = self.config
        s, skill = self.split(next_obs)
        self.fifo.add(s, skill, keep)
        rows = slice(0, self.fifo.filled)
        obs, skills, valid = self.fifo.obs[rows], self.fifo.skill[rows], self.fifo.valid[rows]
        for z, q in enumerate(self.densities):
            q.set_standardization(obs, valid & (skills == z))
        if self.num_skills > 1:
            self.obs_norm.update(s, keep)
        out: dict[str, Tensor] = {}
        for _ in range(cfg.density_steps):
            batch, batch_skill, batch_valid = self.fifo.sample(cfg.density_batch_size)
            nll = torch.zeros((), device=batch.device)
            for z, (q, opt) in enumerate(zip(self.densities, self.density_optimizers)):
                nll = nll + density.fit_step(q, opt, batch, batch_valid & (batch_skill == z)) / self.num_skills
            out["density_nll"] = nll
            self._advance_baseline(nll)
            if self.num_skills > 1:
                w = batch_valid.to(batch.dtype)
                loss = -(self.log_d(batch, batch_skill) * w).sum() / w.sum().clamp(min=1.0)
                self.discriminator_optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.discriminator_optimizer.step()
                out["discriminator_loss"] = loss.detach()
        out["reward_baseline"] = self.baseline.clone()
        return out

    def _advance_baseline(self, nll: Tensor) -> None:
        decay = self.config.center_decay
        if decay is not None:
            # The first step takes the NLL itself, not a decayed mix with the arbitrary 0 it starts from.
            w = 1.0 if self._density_steps == 0 else 1.0 - decay
            # In place: a captured update graph reads the reward's centre at this address.
            self.baseline.lerp_(nll.detach().to(self.baseline.dtype), w)
        self._density_steps += 1


# --------------------------------------------------------------------------------------------------------
# The baseline
# --------------------------------------------------------------------------------------------------------


def smm_task(env: Env, model: SMM) -> Task:
    """The task SAC trains on: the env itself for one skill, ``SkillTask`` for several; rewards from
    ``model`` (collected ones are only logged, the loop relabels every minibatch)."""
    reward_fn = lambda obs, action, next_obs: model.reward(next_obs)  # noqa: E731
    if model.num_skills == 1:
        return EnvTask(env, reward_fn)
    return SkillTask(env, model.num_skills, reward_fn)


def smm_goals(env: Env, config: SMMConfig = SMMConfig(), interactions: int | None = None,
              progress: bool = True) -> tuple[State, dict[str, Any]]:
    """Run the baseline: SAC on the SMM reward for the training budget (``config.train_steps``, or
    ``interactions`` minus the final rollout's N * T; see ``chronogem.baselines.rnd.training_steps``), then
    the N = ``config.num_states`` final states of the trained stochastic policy's episodes of T =
    ``config.episode_length`` steps, rolled out by the mixture of ``config.policies_averaged`` policies of
    training. Returns them (a batched env State, for ``save_smm``) and ``info`` as
    ``rnd_goals`` does (the final reward statistics are SMM's reward, under each state's skill), plus
    ``final_skill_counts`` (how many final states each skill produced)."""
    steps = training_steps(config.num_states, config.episode_length, config.num_envs, config.train_steps,
                           interactions)
    device = bridge.learner_device()
    torch.manual_seed(config.seed)
    model = SMM(env.obs_dim, config, device)
    final, obs, info, _ = run_intrinsic(
        smm_task(env, model), model, config.sac, num_states=config.num_states,
        episode_length=config.episode_length, num_envs=config.num_envs, train_steps=steps, seed=config.seed,
        device=device, progress=progress, log_every=config.log_every, desc=f"SMM {env.name}",
        snapshots=config.policies_averaged if config.policies_averaged > 1 else 0)
    _, skill = model.split(obs)
    info["final_skill_counts"] = torch.bincount(skill, minlength=model.num_skills).tolist()
    state = final if model.num_skills == 1 else final["env"]
    return state, info


def save_smm(path: str, env_name: str, state: State, config: SMMConfig, info: dict[str, Any],
             env_overrides: dict | None = None, extra: dict | None = None) -> None:
    """Write ``smm_goals``' final states as a goal dataset (method "smm"; see
    ``chronogem.baselines.rnd.save_baseline``)."""
    save_baseline(path, "smm", env_name, state, config, info, env_overrides, extra)
