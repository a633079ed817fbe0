"""The random-walk baseline of the paper: N episodes of T uniform random actions from the reset
distribution; the goal set is the last state of each episode. It spends N * T interactions, so at the
budget of a ChronoGEM run (K * N * T) it has K * N episodes.

The whole walk is one jitted program: one reset of the N states, then the N walkers in equal chunks one
after another (``jax.lax.map``), each chunk the env's random walk (``chronogem.envs.walk``, one scan over the
T steps that keeps only the state), so memory is bounded by the N states plus one chunk's step whatever T.
Each walker's actions come from its own key (folded with the step number), so the result does not depend on
the chunk size, and ``chronogem.envs.random_walk`` with the same key walks the same walks.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from chronogem.dataset import save_goals
from chronogem import validate
from chronogem.envs import Env, State, walk


@dataclasses.dataclass(frozen=True)
class RandomWalkConfig:
    """The random-walk baseline's settings."""

    num_states: int = 2**17
    """N: episodes, hence goals (>= 1; replaced by interactions // horizon when a budget is given)."""

    horizon: int = 128
    """T: uniform random steps per episode (>= 1; ChronoGEM's horizon, so both reach as far)."""

    chunk_size: int = 2**16
    """Walkers simulated at once (>= 1; bounds memory; the result does not depend on it)."""

    seed: int = 0
    """Seed of the JAX key (reset and actions; >= 0)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_states", "horizon", "chunk_size")
        validate.integer_at_least(self, 0, "seed")


def num_walkers(config: RandomWalkConfig, interactions: int | None = None) -> int:
    """N: ``config.num_states``, or ``interactions // horizon`` when an interaction budget is given."""
    if interactions is None:
        return config.num_states
    n = int(interactions) // config.horizon
    if n < 1:
        raise ValueError(f"a budget of {interactions} interactions is less than one episode of "
                         f"{config.horizon} steps")
    return n


@functools.partial(jax.jit, static_argnums=(0, 2, 3, 4))
def _random_walk_final(env: Env, key: jax.Array, num: int, horizon: int, chunk_size: int) -> State:
    """The N = ``num`` final states of the walk (one compiled program per env and shapes)."""
    key_reset, key_act = jax.random.split(key)
    state = env.reset(key_reset, num)
    keys = jax.random.split(key_act, num)  # (num,) one per walker
    chunks = -(-num // chunk_size)
    size = -(-num // chunks)  # equal chunks, so one compiled chunk; the padding is at most chunks - 1 walkers
    idx = jnp.minimum(jnp.arange(chunks * size), num - 1)  # pad by repeating the last walker
    split = lambda x: jnp.take(x, idx, axis=0).reshape(chunks, size, *x.shape[1:])  # noqa: E731
    final = jax.lax.map(lambda a: walk(env, a[0], a[1], horizon)[0], (jax.tree_util.tree_map(split, state), split(keys)))
    return jax.tree_util.tree_map(lambda x: x.reshape(chunks * size, *x.shape[2:])[:num], final)


def random_walk_goals(env: Env, config: RandomWalkConfig = RandomWalkConfig(),
                      interactions: int | None = None) -> tuple[State, dict[str, Any]]:
    """Run the baseline: N walks of ``config.horizon`` uniform random steps from the reset distribution
    (N = ``config.num_states``, or ``interactions // horizon`` for a budget, an error below one episode).
    Returns the N final states (a batched State, for ``save_random_walk``) and ``info``: ``num_states``,
    ``horizon``, ``interactions`` (N * T, what the goal set cost) and ``wall_s`` (compilation included)."""
    if config.chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {config.chunk_size}")
    n = num_walkers(config, interactions)
    t0 = time.perf_counter()
    state = _random_walk_final(env, jax.random.key(config.seed), n, config.horizon, min(config.chunk_size, n))
    jax.block_until_ready(state)
    info = {"num_states": n, "horizon": config.horizon, "interactions": n * config.horizon,
            "wall_s": time.perf_counter() - t0}
    return state, info


def save_random_walk(path: str, env_name: str, state: State, config: RandomWalkConfig,
                     env_overrides: dict | None = None, extra: dict | None = None) -> None:
    """Write the baseline's final states as a goal dataset (chronogem.dataset; method "random_walk", no
    ancestry). The recorded config holds the N actually used (it differs from ``config.num_states`` when
    the run was given a budget), and ``interactions`` is N * T."""

    used = dataclasses.replace(config, num_states=state.num)
    save_goals(
        path, env=env_name, obs=np.asarray(state.obs),
        physics={k: np.asarray(v) for k, v in state.physics.items()},
        method="random_walk", config=dataclasses.asdict(used), seed=config.seed,
        interactions=state.num * config.horizon, env_overrides=env_overrides, extra=extra,
    )
