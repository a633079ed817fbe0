"""What RND and SMM share: SAC trained on an intrinsic reward that a reward model (``Bonus``) learns beside
it, the interaction budget's rule (training gets what the final rollout leaves), and the dataset itself,
the last states of N episodes of the final policy (see ``chronogem.baselines.rnd`` for the reasons)."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Protocol

import jax
import numpy as np
import torch
from torch import Tensor

from chronogem import bridge
from chronogem.agents import SAC, Hooks, Loop, Policy, PolicyNet, SACConfig, Task, build_loop, run_loop
from chronogem.agents.collector import step_observed
from chronogem.agents.rollout import policy_rollout
from chronogem.dataset import save_goals
from chronogem.envs import State

# SAC as the baselines run it: the usual MuJoCo settings, a replay ratio of one update per vectorised step
# and a warm-up of uniform actions long enough for the reward model's statistics to settle.
BASELINE_SAC = SACConfig(learning_starts=10_000)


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
