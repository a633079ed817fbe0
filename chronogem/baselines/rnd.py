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
both are a reward model behind the ``Bonus`` protocol below.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Protocol

import jax
import numpy as np
import torch
from torch import Tensor, nn

from chronogem import bridge, validate
from chronogem.agents import (SAC, EnvTask, Hooks, Loop, Policy, PolicyNet, RunningNorm, SACConfig, Task, build_loop, mlp,
                              run_loop)
from chronogem.agents.collector import step_observed
from chronogem.agents.rollout import policy_rollout
from chronogem.dataset import save_goals
from chronogem.envs import Env, State

# SAC as the baselines run it: the usual MuJoCo settings, a replay ratio of one update per vectorised step
# and a warm-up of uniform actions long enough for the reward model's statistics to settle.
BASELINE_SAC = SACConfig(learning_starts=10_000)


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


def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """() mean of x (n,) over the rows where mask (n,) is true (0 for none); masked rows may hold NaN."""
    w = mask.to(x.dtype)
    return torch.where(mask, x, torch.zeros_like(x)).sum() / w.sum().clamp(min=1.0)


class Bonus(Protocol):
    """An intrinsic reward model the shared loop trains alongside SAC: RND, SMM."""

    def reward(self, next_obs: Tensor) -> Tensor:
        """(n,) intrinsic reward of arriving at next_obs (n, obs_dim) (policy observations), no gradient."""
        ...

    def update(self, next_obs: Tensor, keep: Tensor) -> dict[str, Tensor]:
        """Learn from one vectorised step's next observations (num_envs, obs_dim), the rows where ``keep``
        (num_envs,) is true (the others are diverged physics, zeroed). Returns () tensors to log; must not
        synchronise with the host."""
        ...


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
# What RND and SMM share: the budget, the training loop, the final rollout
# --------------------------------------------------------------------------------------------------------


def training_steps(num_states: int, episode_length: int, num_envs: int, train_steps: int,
                   interactions: int | None = None) -> int:
    """Environment steps of training: ``train_steps``, or with an interaction budget what is left of it
    after the final rollout's N * T steps; in both cases rounded down to a multiple of ``num_envs`` (whole
    vectorised steps). A budget below N * T is an error."""
    if num_states < 1 or episode_length < 1 or num_envs < 1:
        raise ValueError(f"num_states, episode_length and num_envs must be >= 1, got {num_states}, "
                         f"{episode_length}, {num_envs}")
    if interactions is None:
        steps = train_steps
    else:
        steps = int(interactions) - num_states * episode_length
        if steps < 0:
            raise ValueError(f"a budget of {interactions} interactions does not cover the final rollout of "
                             f"N * T = {num_states} * {episode_length} = {num_states * episode_length} steps")
    if steps < 0:
        raise ValueError(f"train_steps must be >= 0, got {steps}")
    return steps // num_envs * num_envs


class _Interval:
    """Device-side sums over the vectorised steps since the last history record."""

    def __init__(self, device: torch.device):
        self.device = device
        self.sums: dict[str, Tensor] = {}
        self.steps = 0

    def add(self, values: dict[str, Tensor]) -> None:
        for k, v in values.items():
            v = v.detach().to(torch.float64)
            self.sums[k] = self.sums[k] + v if k in self.sums else v
        self.steps += 1

    def take(self) -> dict[str, Tensor]:
        """The means over the steps since the last take, as () tensors (nothing is read back)."""
        means = {k: v / max(self.steps, 1) for k, v in self.sums.items()}
        self.sums, self.steps = {}, 0
        return means


def train_intrinsic(task: Task, bonus: Bonus, config: SACConfig, *, num_envs: int, episode_length: int,
                    train_steps: int, seed: int, device: torch.device, progress: bool = True,
                    log_every: int = 2**16, desc: str = "intrinsic",
                    snapshots: int = 0) -> tuple[SAC, list[dict[str, float]], list[Policy]]:
    """SAC on ``task`` with the reward of ``bonus``, for ``train_steps`` env steps (a multiple of
    ``num_envs``) in ``num_envs`` parallel envs with episodes of ``episode_length`` steps.

    Each vectorised step is ``chronogem.agents.Loop.step``, with every minibatch relabelled by the current
    bonus (inside the update, a captured graph included); then the bonus learns from the step's next
    observations. Every ``log_every`` env steps (and at the end) the host reads the statistics back once
    into a history record: env_steps, updates, intrinsic_reward (mean collected reward), the bonus' logged
    values (means), the last update's SAC losses, diverged, time_s, steps_per_s. Torch must be seeded by
    the caller; ``seed`` gives the minibatch generator and the collector's key. With ``snapshots`` = S > 0,
    frozen copies of the policy are also taken at S evenly spaced points of training, the last one at its
    end (SMM's historical averaging); returns the learner, the history and those snapshot policies."""

    if train_steps % num_envs:
        raise ValueError(f"train_steps ({train_steps}) must be a multiple of num_envs ({num_envs})")

    def relabel(sample: dict[str, Tensor]) -> dict[str, Tensor]:
        return {**sample, "reward": bonus.reward(sample["next_obs"])}

    loop = build_loop(task, config, num_envs, episode_length, min(config.buffer_size, max(train_steps, num_envs)),
                      device, seed, relabel=relabel)
    interval = _Interval(device)
    iterations = train_steps // num_envs
    # Snapshot after these iterations (1-based): the i-th of S evenly spaced points, the last one the end.
    snapshot_at = {max(1, round(iterations * (i + 1) / snapshots)) for i in range(snapshots)} if snapshots else set()
    frozen: list[Policy] = []

    def after_step(loop: Loop, batch: dict[str, Tensor]) -> None:
        logged = bonus.update(batch["next_obs"], batch["keep"])
        interval.add({"intrinsic_reward": masked_mean(batch["reward"], batch["keep"]), **logged})
        if loop.env_steps // num_envs in snapshot_at:
            frozen.append(frozen_policy(loop.sac))

    hooks = Hooks(after_step=after_step, read=lambda loop, elapsed: _record(loop, interval, elapsed), shown=("intrinsic_reward",))
    history = run_loop(loop, train_steps, progress, log_every, hooks, desc=desc)
    return loop.sac, history, frozen


def frozen_policy(sac: SAC) -> Policy:
    """The stochastic policy of ``sac`` as it is now (a copy of its actor and normaliser, on its device)."""
    return PolicyNet.of(sac, deterministic=False)


def mixture_policy(policies: list[Policy], num: int) -> Policy:
    """One policy for a batch of ``num`` rows: rows are dealt to ``policies`` in contiguous, as equal as
    possible groups, each acting with its own (the uniform mixture of past policies, one draw per episode)."""
    bounds = np.linspace(0, num, len(policies) + 1).round().astype(int)

    def act(obs: Tensor) -> Tensor:
        return torch.cat([p(obs[a:b]) for p, a, b in zip(policies, bounds[:-1], bounds[1:]) if b > a])

    return act


def _record(loop: Loop, interval: _Interval, elapsed: float) -> dict[str, float]:
    """One history entry: the only place the training loop reads values back from the device (once)."""
    record = loop.read(interval.take())
    for k in ("episode_return", "episode_length", "episodes", "terminated"):  # no episodes to speak of here
        record.pop(k)
    record["time_s"] = elapsed
    record["steps_per_s"] = loop.env_steps / max(elapsed, 1e-9)
    return record


def final_states(task: Task, policy: Policy, num: int, episode_length: int, key: jax.Array,
                 device: torch.device) -> tuple[Any, Tensor, Tensor]:
    """Reset ``num`` envs with ``key`` and step them ``episode_length`` times with ``policy`` (raw
    observations -> actions, torch). Returns the final task states (a batched pytree), their observations
    (num, obs_dim) as torch tensors, and (num,) bool, true where the physics diverged at some step (its
    state holds NaN/inf; kept, so the set has exactly ``num`` rows, and counted by the caller). The reset
    and the step are jitted once each; no host synchronisation until the caller reads the results."""
    reset = jax.jit(lambda k: task.reset(k, num))
    step = jax.jit(lambda s, a: step_observed(task, s, a))
    # Committed to the device like every later state (those follow actions handed over by DLPack), so the
    # step sees one signature and compiles once.
    state = jax.device_put(reset(key), jax.devices()[0])
    # The carry is the step's output: (task state, observation, finite rows).
    carry = (state, task.observe(state), None)
    diverged = torch.zeros(num, dtype=torch.bool, device=device)
    for _, _, carry in policy_rollout(lambda c, a: step(c[0], a), carry,
                                      lambda c: policy(bridge.to_torch(c[1]).to(device)), episode_length):
        diverged |= ~bridge.to_torch(carry[2]).to(device)
    return carry[0], bridge.to_torch(carry[1]).to(device), diverged


def run_intrinsic(task: Task, bonus: Bonus, sac_config: SACConfig, *, num_states: int, episode_length: int,
                  num_envs: int, train_steps: int, seed: int, device: torch.device, progress: bool,
                  log_every: int, desc: str, snapshots: int = 0) -> tuple[Any, Tensor, dict[str, Any], SAC]:
    """Train (``train_intrinsic``) then roll the final policy out (``final_states``), or with ``snapshots``
    = S > 0 the uniform mixture of S policies taken during training (each rolls out about N/S of the
    episodes; historical averaging): the final task states,
    their observations, ``info`` (num_states, horizon, interactions = train_steps + N * T, train_steps,
    rollout_steps, updates, diverged_final, wall_s, history, and ``final_reward_*``: mean, std, min and max
    of the bonus' reward of the final states) and the learner. ``train_steps`` must already follow the
    budget rule (``training_steps``)."""
    t0 = time.perf_counter()
    sac, history, frozen = train_intrinsic(task, bonus, sac_config, num_envs=num_envs, episode_length=episode_length,
                                           train_steps=train_steps, seed=seed, device=device, progress=progress,
                                           log_every=log_every, desc=desc, snapshots=snapshots)
    # The collector draws its resets from key(seed); the final rollout from a key folded off it.
    key_final = jax.random.fold_in(jax.random.key(seed), 1)
    policy = mixture_policy(frozen, num_states) if frozen else sac.act
    state, obs, diverged = final_states(task, policy, num_states, episode_length, key_final, device)
    r = bonus.reward(torch.where(diverged[:, None], torch.zeros_like(obs), obs))
    stats = torch.stack([r.mean(), r.std() if r.numel() > 1 else torch.zeros_like(r[0]), r.min(), r.max(),
                         diverged.sum().to(r.dtype)]).tolist()
    jax.block_until_ready(state)
    info: dict[str, Any] = {
        "num_states": num_states, "horizon": episode_length,
        "interactions": train_steps + num_states * episode_length,
        "train_steps": train_steps, "rollout_steps": num_states * episode_length,
        "updates": history[-1]["updates"] if history else 0,
        "final_reward_mean": stats[0], "final_reward_std": stats[1], "final_reward_min": stats[2],
        "final_reward_max": stats[3], "diverged_final": int(stats[4]), "policies_averaged": max(1, len(frozen)),
        "wall_s": time.perf_counter() - t0, "history": history,
    }
    return state, obs, info, sac


def save_baseline(path: str, method: str, env_name: str, state: State, config: Any, info: dict[str, Any],
                  env_overrides: dict | None = None, extra: dict | None = None) -> None:
    """Write a learned baseline's final states as a goal dataset (chronogem.dataset; no ancestry). The
    recorded config holds the N actually used; ``interactions`` is ``info["interactions"]`` (training and
    final rollout); ``extra`` gets ``info`` (training history included) and ``extra``."""

    used = dataclasses.replace(config, num_states=state.num)
    save_goals(
        path, env=env_name, obs=np.asarray(state.obs),
        physics={k: np.asarray(v) for k, v in state.physics.items()},
        method=method, config=dataclasses.asdict(used), seed=config.seed,
        interactions=info["interactions"], env_overrides=env_overrides, extra={**info, **(extra or {})},
    )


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
