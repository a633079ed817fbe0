"""The JAX side of SAC: a ``Task`` (a batched JAX simulation plus a torch reward) and the ``Collector``
that steps ``num_envs`` copies of it at once.

Actions are computed in torch, handed to JAX through ``chronogem.bridge`` (zero copy), the jitted step
runs, next observations come back the same way, and finished or diverged envs are reset inside one more
jitted function. A step is split in two (``begin``: the policy acts and the env step is dispatched;
``finish``: rewards, bookkeeping, resets) so that a training loop can queue its gradient updates between
them, and the GPU runs the env step and the updates at the same time.
"""

from __future__ import annotations

import concurrent.futures
from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor

from chronogem import bridge
from chronogem.agents.rollout import as_action, step_with
from chronogem.envs.core import Env, batch_placement

PyTree = Any
Policy = Callable[[Tensor], Tensor]  # (num, obs_dim) observations -> (num, action_dim) actions
RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]  # (obs, action, next_obs) -> (num,) reward


@runtime_checkable
class Task(Protocol):
    """What SAC trains on: a batched JAX simulation seen through a policy observation, and a torch reward.

    ``reset``, ``step`` and ``observe`` are pure and jittable; the state is any pytree whose leaves share a
    leading axis of length ``num`` (an env State, possibly with task data such as goals)."""

    env: Env
    """The env the task runs on."""
    obs_dim: int
    action_dim: int
    action_low: np.ndarray  # (action_dim,)
    action_high: np.ndarray  # (action_dim,)

    def reset(self, key: jax.Array, num: int) -> PyTree:
        """``num`` fresh states (and task data) drawn with ``key``."""
        ...

    def step(self, state: PyTree, action: jax.Array) -> PyTree:
        """Advance every state by one step; ``action`` is (num, action_dim)."""
        ...

    def observe(self, state: PyTree) -> jax.Array:
        """(num, obs_dim) what the policy observes."""
        ...

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        """(num,) rewards and (num,) bool terminations of transitions obs -> next_obs under action."""
        ...


class EnvTask:
    """A chronogem Env with a torch reward on (obs, action, next_obs); never terminates (episodes end by
    the collector's time limit)."""

    def __init__(self, env: Env, reward_fn: RewardFn):
        self.env = env
        self.reward_fn = reward_fn
        self.obs_dim = env.obs_dim
        self.action_dim = env.action_dim
        self.action_low = np.asarray(env.action_low, np.float32)
        self.action_high = np.asarray(env.action_high, np.float32)

    def reset(self, key: jax.Array, num: int) -> PyTree:
        return self.env.reset(key, num)

    def step(self, state: PyTree, action: jax.Array) -> PyTree:
        return self.env.step(state, action)

    def observe(self, state: PyTree) -> jax.Array:
        return self.env.observe(state)

    def reward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        r = self.reward_fn(obs, action, next_obs)
        return r, torch.zeros(r.shape, dtype=torch.bool, device=r.device)


def finite_rows(tree: PyTree) -> jax.Array:
    """(num,) true where every floating-point leaf of the batched pytree is finite."""
    ok = None
    for leaf in jax.tree_util.tree_leaves(tree):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            row = jnp.all(jnp.isfinite(leaf.reshape(leaf.shape[0], -1)), axis=1)
            ok = row if ok is None else ok & row
    if ok is None:
        raise ValueError("finite_rows: the pytree has no floating-point leaf")
    return ok


def where_rows(mask: jax.Array, a: PyTree, b: PyTree) -> PyTree:
    """Row-wise select between two batched pytrees of the same structure: a where ``mask`` (num,), else b."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


def _reset_observed(task: Task, key: jax.Array, num: int) -> tuple[PyTree, jax.Array]:
    state = task.reset(key, num)
    return state, task.observe(state)


def step_observed(task: Task, state: PyTree, action: jax.Array) -> tuple[PyTree, jax.Array, jax.Array]:
    """One step of ``task``: the new state, its observation, and (num,) true where both are finite."""
    state = task.step(state, action)
    obs = task.observe(state)
    return state, obs, finite_rows(state) & jnp.all(jnp.isfinite(obs), axis=1)


def _step_and_draw(step_fn: Callable, reset_fn: Callable, state: PyTree, action: jax.Array,
                   key: jax.Array) -> tuple[PyTree, jax.Array, jax.Array, tuple[PyTree, jax.Array]]:
    """A worker thread's half of a step: the step and a fresh batch (state, observations) for the envs that
    the step will leave done (``_keep_fresh``)."""
    return (*step_fn(state, action), reset_fn(key))


def _keep_fresh(state: PyTree, obs: jax.Array, fresh: PyTree, fresh_obs: jax.Array,
                done: jax.Array) -> tuple[PyTree, jax.Array]:
    """``_reset_done`` with the fresh batch drawn already: row by row, the same states and observations."""
    return where_rows(done, fresh, state), jnp.where(done[:, None], fresh_obs, obs)


def _reset_done(task: Task, num: int, state: PyTree, done: jax.Array, key: jax.Array) -> tuple[PyTree, jax.Array]:
    # Fixed shapes: a fresh batch is drawn for every env and kept only where done, so this compiles once.
    fresh = task.reset(key, num)
    state = where_rows(done, fresh, state)
    return state, task.observe(state)


class Collector:
    """Steps ``num_envs`` copies of a task in lockstep with a torch policy, resetting finished envs.

    The batched JAX state, the current observations, per-env step counters and running returns all stay
    on the device. Each ``collect`` runs two jitted functions (the step, then the reset of finished envs),
    each compiled once. Envs end their episode when the task terminates them or after ``episode_length``
    steps (truncation; the transition still bootstraps). An env whose next state holds a non-finite value
    has diverged: its transition is marked not to be kept, it is reset, and ``diverged`` counts it; its
    episode is not reported as finished.

    The reset draws a fresh state for every env at every step and keeps it only where an env is done:
    fixed shapes, so one compilation and no branch on the host, at the price of one batched reset per step
    (cheaper than a step for the bodies, which reset with one forward pass and step several substeps).
    ``device`` is where the returned tensors live; by default the device JAX simulates on, so nothing is
    copied. ``devices`` are the JAX devices the batch is split over (``chronogem.envs.batch_placement``;
    default: every CPU core's device on a CPU, one device on a GPU), so that on a CPU an XLA-compiled env
    step runs on every core while torch learns; the hand-overs then copy (small next to a step). An env
    whose engine threads its own step (``Env.splits_batch`` false: MuJoCo C) keeps the batch on one.
    """

    def __init__(self, task: Task, num_envs: int, episode_length: int, key: jax.Array,
                 device: torch.device | str | None = None, devices: list[jax.Device] | None = None):
        if num_envs < 1 or episode_length < 1:
            raise ValueError(f"Collector: num_envs and episode_length must be >= 1, got {num_envs}, {episode_length}")
        self.task = task
        self.num_envs = num_envs
        self.episode_length = episode_length
        if not task.env.splits_batch:  # the engine spreads a batch over its own threads (MuJoCo C)
            devices = (devices or jax.devices())[:1]
        self.placement = batch_placement(num_envs, devices)
        # A step that calls back into Python runs before JAX returns: ``begin`` hands it to this thread.
        self._worker = (None if task.env.splits_batch else
                        concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="collector"))
        self._reset_fn = jax.jit(lambda k: _reset_observed(task, k, num_envs))
        self._step_fn = jax.jit(lambda s, a: step_observed(task, s, a))
        self._reset_done_fn = jax.jit(lambda s, d, k: _reset_done(task, num_envs, s, d, k))
        self._keep_fn = jax.jit(_keep_fresh)
        self._device = torch.device(device) if device is not None else None
        self.reset(key)
        self.diverged = torch.zeros((), dtype=torch.int64, device=self.device)
        """Transitions dropped so far because the physics diverged."""

    def reset(self, key: jax.Array) -> None:
        """Start every env afresh from states drawn with ``key`` (the collector's key becomes ``key``'s
        successor); step counters and running returns start from zero. Reuses the compiled reset."""
        self.key, key_reset = jax.random.split(key)
        state, obs = self._reset_fn(key_reset)
        # Committed to the batch's placement like every later state (those come back from arrays handed
        # over by DLPack), so the jitted functions always see one signature.
        self.state, obs = jax.device_put((state, obs), self.placement)
        self.device = self._device if self._device is not None else bridge.to_torch(obs).device
        self.obs = self._to_torch(obs)  # (num_envs, obs_dim)
        self.steps = torch.zeros(self.num_envs, dtype=torch.int64, device=self.device)
        self.episode_return = torch.zeros(self.num_envs, dtype=torch.float32, device=self.device)

    def _to_torch(self, x: jax.Array) -> Tensor:
        return bridge.to_torch(x).to(self.device)

    def state_dict(self) -> dict[str, Any]:
        """Everything ``collect`` continues from, as CPU tensors: the leaves of the batched task state, the
        JAX key, the current observations, step counters, running returns and the divergence count.
        Reads the device back: call it at checkpoint time, not inside the loop."""
        key, typed = bridge.key_to_torch(self.key)
        return {
            "state": [bridge.to_host(x) for x in jax.tree_util.tree_leaves(self.state)],
            "key": key, "typed_key": typed,
            "obs": self.obs.cpu().clone(), "steps": self.steps.cpu().clone(),
            "episode_return": self.episode_return.cpu().clone(), "diverged": self.diverged.cpu().clone(),
        }

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Continue from what ``state_dict`` saved (same task and ``num_envs``); the compiled functions are
        reused, since the restored state has the same structure, shapes and dtypes."""
        leaves, treedef = jax.tree_util.tree_flatten(self.state)
        if len(saved["state"]) != len(leaves):
            raise ValueError(f"Collector.load_state_dict: {len(saved['state'])} saved state leaves, the task's "
                             f"state has {len(leaves)}")
        restored = []
        for now, t in zip(leaves, saved["state"]):
            x = bridge.from_host(t, dtype=now.dtype)
            if x.shape != now.shape:
                raise ValueError(f"Collector.load_state_dict: a saved state leaf has shape {x.shape}, the "
                                 f"task's has {now.shape}")
            restored.append(x)
        self.state = jax.device_put(jax.tree_util.tree_unflatten(treedef, restored), self.placement)
        self.key = bridge.key_from_torch(saved["key"], saved["typed_key"])
        self.obs = saved["obs"].to(self.device)
        self.steps = saved["steps"].to(self.device)
        self.episode_return = saved["episode_return"].to(self.device)
        self.diverged = saved["diverged"].to(self.device)

    def begin(self, policy: Policy) -> "PendingStep":
        """The first half of a step: ``policy`` (raw observations -> actions, torch) acts on the current
        observations and the env step is dispatched to JAX, which runs it asynchronously. Queue other
        device work (gradient updates) before ``finish``; the next ``begin`` must follow that ``finish``.

        JAX runs a computation that calls back into Python (MuJoCo C's step: ``Env.splits_batch`` false)
        before the call returns, so such a step is handed to a worker thread instead: torch's updates then
        run while it steps (``mj_step`` and torch's kernels both release the GIL)."""
        self.key, key_reset = jax.random.split(self.key)
        obs = self.obs
        action = as_action(policy(obs))
        if self._worker is None:
            stepped = step_with(self._step_fn, self.state, action, self.placement)
        else:  # the fresh states that finish keeps for done envs are drawn there too (they need no done)
            stepped = self._worker.submit(_step_and_draw, self._step_fn, self._reset_fn, self.state,
                                          bridge.to_jax(action, self.placement), key_reset)
        return PendingStep(obs, action, stepped, key_reset)

    def finish(self, pending: "PendingStep") -> dict[str, Tensor]:
        """The second half of a step: rewards, time limits, divergence, the reset of finished envs. Returns
        the batch, all (num_envs, ...) tensors on the device: obs, action, reward, next_obs, terminated,
        truncated, keep (false for diverged transitions, which must not be stored), done (the env was
        reset), and for envs whose episode just finished normally (``episode_done``) its
        ``episode_return`` and ``episode_length`` (zero elsewhere)."""
        obs, action = pending.obs, pending.action
        next_state, stepped_obs, finite, *fresh = pending.result()
        next_obs = self._to_torch(stepped_obs)
        keep = self._to_torch(finite)
        # Diverged rows are zeroed before the reward sees them, so NaN cannot leak into reward statistics.
        safe_next_obs = torch.where(keep[:, None], next_obs, torch.zeros_like(next_obs))
        reward, terminated = self.task.reward(obs, action, safe_next_obs)
        reward = torch.where(keep, reward.to(torch.float32), torch.zeros_like(reward, dtype=torch.float32))
        terminated = terminated.to(torch.bool) & keep

        steps = self.steps + 1
        truncated = (steps >= self.episode_length) & keep
        episode_done = terminated | truncated
        done = episode_done | ~keep
        episode_return = self.episode_return + reward
        if fresh:
            self.state, new_obs = self._keep_fn(next_state, stepped_obs, *fresh[0], bridge.to_jax(done, self.placement))
        else:
            self.state, new_obs = self._reset_done_fn(next_state, bridge.to_jax(done, self.placement),
                                                      pending.key_reset)
        self.obs = self._to_torch(new_obs)
        self.steps = torch.where(done, torch.zeros_like(steps), steps)
        self.episode_return = torch.where(done, torch.zeros_like(episode_return), episode_return)
        self.diverged += (~keep).sum()
        return {
            "obs": obs, "action": action, "reward": reward, "next_obs": safe_next_obs,
            "terminated": terminated, "truncated": truncated, "keep": keep, "done": done,
            "episode_done": episode_done,
            "episode_return": torch.where(episode_done, episode_return, torch.zeros_like(episode_return)),
            "episode_length": torch.where(episode_done, steps, torch.zeros_like(steps)),
        }

    def collect(self, policy: Policy) -> dict[str, Tensor]:
        """Step every env once with ``policy``: ``begin`` then ``finish`` (see there for the batch)."""
        return self.finish(self.begin(policy))


class PendingStep(NamedTuple):
    """A dispatched env step (``Collector.begin``) waiting for its ``finish``."""

    obs: Tensor  # (num_envs, obs_dim) the observations acted on
    action: Tensor  # (num_envs, action_dim)
    stepped: Any  # (next task state, (num_envs, obs_dim) observations, (num_envs,) finite), or a Future of it
    key_reset: jax.Array  # the key of the resets in ``finish``

    def result(self) -> tuple[PyTree, jax.Array, jax.Array]:
        """The step's (next state, observations, finite), waiting for a worker thread's step."""
        return self.stepped.result() if isinstance(self.stepped, concurrent.futures.Future) else self.stepped


def uniform_policy(low: np.ndarray, high: np.ndarray, device: torch.device | str | None = None) -> Policy:
    """A policy drawing actions uniformly in the box [low, high] (torch's global generator)."""
    lo = torch.as_tensor(low, dtype=torch.float32, device=device)
    hi = torch.as_tensor(high, dtype=torch.float32, device=device)

    def policy(obs: Tensor) -> Tensor:
        return lo + (hi - lo) * torch.rand(obs.shape[0], lo.shape[0], device=lo.device)

    return policy


def evaluate(collector: Collector, policy: Policy, key: jax.Array) -> Tensor:
    """() mean return of the episodes that the collector's envs finish within ``episode_length`` steps of
    ``policy`` after a fresh reset with ``key`` (every env finishes at least one; an env that terminates
    early starts another). Keep one collector for evaluation: it compiles once and is reused."""
    collector.reset(key)
    total = torch.zeros((), dtype=torch.float64, device=collector.device)
    count = torch.zeros((), dtype=torch.float64, device=collector.device)
    for _ in range(collector.episode_length):
        batch = collector.collect(policy)
        total += batch["episode_return"].sum()
        count += batch["episode_done"].sum()
    return total / count.clamp(min=1.0)
