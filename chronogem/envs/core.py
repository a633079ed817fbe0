"""The batched environment interface: a State pytree, the Env protocol, and branching helpers.

Every environment is a set of pure functions over a batch of states. A batch is a ``State`` whose leaves
all share a leading axis of length ``num``; nothing in an env holds mutable Python state, so ``reset``,
``step`` and ``observe`` can be jitted, vmapped and scanned freely. ChronoGEM branches a batch with
``replicate`` and resamples it with ``take``; both work on any env's State because they only touch the
leading axis of every leaf.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

PyTree = Any


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """A batch of environment states.

    Every leaf has a leading axis of length ``num`` (the batch).
    """

    physics: PyTree
    """Everything needed to continue the simulation from here: a dict of arrays, env-specific
    (the maze: ``pos`` (num, 2); the bodies: ``qpos`` (num, nq), ``qvel`` (num, nv),
    ``qacc_warmstart`` (num, nv))."""

    obs: jax.Array
    """The observation of each state, (num, obs_dim), kept consistent with ``physics`` by reset/step."""

    @property
    def num(self) -> int:
        """The batch size."""
        return self.obs.shape[0]


@runtime_checkable
class Env(Protocol):
    """What every registered environment provides. All array methods are batched and jittable."""

    name: str
    obs_dim: int
    action_dim: int
    action_low: np.ndarray  # (action_dim,)
    action_high: np.ndarray  # (action_dim,)
    body_names: tuple[str, ...]

    def reset(self, key: jax.Array, num: int) -> State:
        """``num`` states drawn from the reset distribution with ``key``."""
        ...

    def step(self, state: State, action: jax.Array) -> State:
        """Advance each state by one control step; ``action`` is (num, action_dim) and is clipped to
        the action bounds. Action scaling and action repeat happen here. Never terminates."""
        ...

    def observe(self, state: State) -> jax.Array:
        """(num, obs_dim) observations."""
        ...

    def root_xy(self, state: State) -> jax.Array:
        """(num, 2) ground-plane position of the root (the maze: the point itself)."""
        ...

    def torso_height(self, state: State) -> jax.Array:
        """(num,) height of the torso above the floor (the maze: zero, it is flat)."""
        ...

    coordinate_names: tuple[str, ...]
    """The names of ``coordinates``' columns."""

    def coordinates(self, physics: PyTree) -> jax.Array:
        """(num, d) intrinsic coordinates of physics states (``State.physics``): coordinates in which the
        reachable states have a density (the maze: the point; the bodies: the generalised positions, each
        free or ball joint's orientation as a rotation vector), unlike the observations of the bodies, which
        lie on a lower-dimensional manifold."""
        ...

    velocity_dim: int
    """Columns of ``velocities`` (the maze: 0, its point has no velocity)."""

    engine: str
    """What steps the env: "jax" (the maze's own arithmetic), "mjx" or "mujoco" (MuJoCo C), for the records."""

    splits_batch: bool
    """Whether a batch steps faster split over the host's devices (``batch_placement``): true where XLA
    compiles the step (the maze, MJX), false where the engine threads it itself (MuJoCo C)."""

    def velocities(self, physics: PyTree) -> jax.Array:
        """(num, velocity_dim) the generalised velocities of physics states (the bodies: MuJoCo's qvel), what
        a policy needs beside the positions to know where the body is going."""
        ...


def quat_to_rotvec(q: jax.Array) -> jax.Array:
    """(..., 3) rotation vectors (axis times angle in [0, pi]) of unit quaternions (..., 4) in MuJoCo's
    (w, x, y, z) order; q and -q give the same vector."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    q = jnp.where(q[..., :1] < 0, -q, q)  # w >= 0: the angle in [0, pi]
    w, v = q[..., 0], q[..., 1:]
    s = jnp.linalg.norm(v, axis=-1)
    angle = 2.0 * jnp.arctan2(s, w)
    # angle / s -> 2 as s -> 0 (the small-angle limit), without dividing by zero
    scale = jnp.where(s > 1e-7, angle / jnp.where(s > 1e-7, s, 1.0), 2.0)
    return v * scale[..., None]


def batch_placement(num: int, devices: list[jax.Device] | None = None) -> jax.sharding.Sharding:
    """Where a batch of ``num`` states lives: split along the batch axis over ``devices`` (default: JAX's
    CPU devices when JAX computes on the CPU, which ``chronogem``'s import makes one per core), so that a
    jitted step runs on every core; one device (the default device) on a GPU, when there is one device, or
    when the devices do not divide ``num``. Rows are computed independently either way, but XLA may
    vectorise a shard's shape differently from the whole batch's, so the two agree to rounding, not
    bit for bit."""
    if devices is None:
        devices = jax.devices() if jax.devices()[0].platform == "cpu" else jax.devices()[:1]
    if len(devices) < 2 or num % len(devices):
        return jax.sharding.SingleDeviceSharding(devices[0])
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))


def replicate(state: PyTree, k: int) -> PyTree:
    """Each state ``k`` times, copies adjacent: row ``i * k + j`` is copy ``j`` of state ``i``."""
    if k < 1:
        raise ValueError(f"replicate needs k >= 1, got {k}")
    return jax.tree_util.tree_map(lambda x: jnp.repeat(x, k, axis=0), state)


def take(state: PyTree, idx: jax.Array) -> PyTree:
    """The states at integer indices ``idx`` (shape (m,)), in that order, repeats allowed."""
    return jax.tree_util.tree_map(lambda x: jnp.take(x, idx, axis=0), state)


def uniform_actions(env: Env, key: jax.Array, num: int) -> jax.Array:
    """(num, action_dim) actions drawn uniformly inside the env's action bounds."""
    low = jnp.asarray(env.action_low, jnp.float32)
    high = jnp.asarray(env.action_high, jnp.float32)
    return jax.random.uniform(key, (num, env.action_dim), jnp.float32, low, high)


def clip_actions(env: Env, action: jax.Array) -> jax.Array:
    """Actions clipped to the env's bounds, with a shape check that fails at trace time."""
    if action.ndim != 2 or action.shape[1] != env.action_dim:
        raise ValueError(
            f"{env.name}: actions must have shape (num, {env.action_dim}), got {tuple(action.shape)}"
        )
    return jnp.clip(action, env.action_low, env.action_high)


def step_in_chunks(env: Env, state: State, action: jax.Array, chunk: int | None) -> State:
    """``env.step`` on ``chunk`` states at a time, one chunk after another (``jax.lax.map``; the last
    ``num % chunk`` states in one more call), so that the step's working memory (MJX's contacts and solver
    buffers, which scale with the batch) is a chunk's, not the batch's. None, or a batch of at most
    ``chunk``: one call. The rows are the same as one call's, to the rounding of a different batch shape."""
    num = state.num
    if chunk is None or num <= chunk:
        return env.step(state, action)
    if chunk < 1:
        raise ValueError(f"step_in_chunks needs chunk >= 1 or None, got {chunk}")
    head = num - num % chunk
    split = lambda x: x[:head].reshape(head // chunk, chunk, *x.shape[1:])  # noqa: E731
    mapped = jax.lax.map(lambda sa: env.step(*sa), jax.tree_util.tree_map(split, (state, action)))
    out = jax.tree_util.tree_map(lambda x: x.reshape(head, *x.shape[2:]), mapped)
    if head == num:
        return out
    tail = env.step(*jax.tree_util.tree_map(lambda x: x[head:], (state, action)))
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), out, tail)


def rollout(env: Env, state: State, actions: jax.Array) -> tuple[State, jax.Array]:
    """Step through ``actions`` (T, num, action_dim); returns the final state and the (T, num, obs_dim)
    observations after each step. Jittable; one compiled body whatever T."""

    def body(s: State, a: jax.Array) -> tuple[State, jax.Array]:
        s = env.step(s, a)
        return s, s.obs

    return jax.lax.scan(body, state, actions)


def walker_actions(env: Env, keys: jax.Array, t: jax.Array) -> jax.Array:
    """(num, action_dim) uniform actions at step ``t``, walker i drawing from ``keys[i]`` folded with ``t``: a
    walker's actions do not depend on the others, so a walk split into chunks draws the same ones."""
    low = jnp.asarray(env.action_low, jnp.float32)
    high = jnp.asarray(env.action_high, jnp.float32)
    return jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, t), (env.action_dim,), jnp.float32, low,
                                                 high))(keys)


def walk(env: Env, state: State, keys: jax.Array, horizon: int,
         observations: bool = False) -> tuple[State, jax.Array | None]:
    """``horizon`` uniform random steps of the batch ``state`` (``walker_actions`` with ``keys`` (num,)), as one
    scan: the final state, and with ``observations`` the (horizon, num, obs_dim) observations after each
    step (else None: memory for the states only, whatever the horizon)."""

    def body(s: State, t: jax.Array) -> tuple[State, jax.Array | None]:
        s = env.step(s, walker_actions(env, keys, t))
        return s, (s.obs if observations else None)

    return jax.lax.scan(body, state, jnp.arange(horizon))


def random_walk(env: Env, key: jax.Array, num: int, horizon: int) -> jax.Array:
    """Observations (horizon, num, obs_dim) of ``num`` uniform random walks of ``horizon`` steps from the
    reset distribution (jit it; the walk runs as one scan). The walk of the random-walk baseline
    (``chronogem.baselines.random_walk_goals``) with the same key: its goals are the last row's states."""
    key_reset, key_act = jax.random.split(key)
    state = env.reset(key_reset, num)
    return walk(env, state, jax.random.split(key_act, num), horizon, observations=True)[1]
