"""MuJoCo C as a body's engine: a batch stepped on a pool of threads, called from JAX.

MJX compiles each body's step with XLA, which is what a GPU wants; on a CPU the C library steps the same
``MjModel`` 2 to 8 times faster (``benchmarks/engine_speed.py``), and compiles nothing. ``CEngine`` holds
the model, one ``MjData`` per thread and the thread pool; ``step`` and ``kinematics`` are ``jax.pure_callback``s,
so a body on this engine keeps the ``Env`` interface: its ``reset`` and ``step`` are still jittable, and
scan, ``replicate`` and ``take`` work on its ``State`` as on MJX's.

Each state is set into a thread's ``MjData`` with ``mj_setState`` (qpos, qvel, the solver's warm start and
the control), stepped ``n_substeps`` times by one ``mj_step`` call and read back with ``mj_getState``; the
bodies' positions come from ``mj_kinematics`` of the new pose, as MJX's step gives them. The warm start
travels with the State, so a single Newton iteration continues from where the last step left it, as on
MJX. MuJoCo's Python bindings release the GIL inside ``mj_step``, so the threads step in parallel (and
torch's updates on another thread run meanwhile: ``agents.Collector``). The State keeps JAX's default
float (float32); MuJoCo computes in float64 between the hand-overs.

``mujoco.rollout`` (MuJoCo's own C++ thread pool) was measured in this place: it returns no final warm
start, and where one can be rebuilt from its states (semi-implicit Euler: the last substep's acceleration
is the change of qvel over the timestep) it stepped walker2d 15% slower than this loop and the C3PO
iteration no faster within this CPU's noise (docs/environments.md).
"""

from __future__ import annotations

import concurrent.futures
import threading
from typing import Callable

import jax
import mujoco
import numpy as np

_S = mujoco.mjtState
_STATE_IN = int(_S.mjSTATE_QPOS | _S.mjSTATE_QVEL | _S.mjSTATE_WARMSTART | _S.mjSTATE_CTRL)
_STATE_OUT = int(_S.mjSTATE_QPOS | _S.mjSTATE_QVEL | _S.mjSTATE_WARMSTART)


class CEngine:
    """A body's ``MjModel`` stepped on MuJoCo C by ``threads`` threads (see the module docstring).

    Arrays in and out of the host functions are NumPy, (num, ...) per state; ``num`` is split into one
    contiguous chunk per thread. Calls are serialised (one batch at a time), so that the threads' ``MjData``
    are never shared between two batches."""

    def __init__(self, model: mujoco.MjModel, n_substeps: int, threads: int):
        if n_substeps < 1 or threads < 1:
            raise ValueError(f"CEngine: n_substeps and threads must be >= 1, got {n_substeps}, {threads}")
        self.model = model
        self.n_substeps = n_substeps
        self.threads = threads
        self.nq, self.nv, self.nu = model.nq, model.nv, model.nu
        self.obs_dim = 3 * (model.nbody - 1)
        self._lock = threading.Lock()
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None  # started on first use
        self._datas = [mujoco.MjData(model) for _ in range(threads)]

    def _map(self, fn: Callable[[mujoco.MjData, int, int], None], num: int) -> None:
        """``fn(data, lo, hi)`` on each thread's chunk [lo, hi) of ``num`` rows, in parallel."""
        chunks = min(self.threads, num)
        bounds = np.linspace(0, num, chunks + 1).astype(int)
        if chunks <= 1:
            fn(self._datas[0], 0, num)
            return
        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(self.threads, thread_name_prefix="mujoco")
        futures = [self._pool.submit(fn, self._datas[c], bounds[c], bounds[c + 1]) for c in range(chunks)]
        for f in futures:
            f.result()  # re-raises a thread's exception here

    def step(self, qpos: np.ndarray, qvel: np.ndarray, warmstart: np.ndarray,
             ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``n_substeps`` physics steps of every state with its control held: the new (num, nq) qpos,
        (num, nv) qvel and (num, nv) warm start, and (num, obs_dim) body positions of the new pose."""
        m, num = self.model, qpos.shape[0]
        state_in = np.concatenate([qpos, qvel, warmstart, ctrl], axis=1).astype(np.float64)
        state_out = np.empty((num, self.nq + 2 * self.nv))
        xpos = np.empty((num, self.obs_dim))

        def chunk(d: mujoco.MjData, lo: int, hi: int) -> None:
            for i in range(lo, hi):
                mujoco.mj_setState(m, d, state_in[i], _STATE_IN)
                mujoco.mj_step(m, d, self.n_substeps)
                mujoco.mj_kinematics(m, d)
                mujoco.mj_getState(m, d, state_out[i], _STATE_OUT)
                xpos[i] = d.xpos[1:].reshape(-1)

        with self._lock:
            self._map(chunk, num)
        nq, nv = self.nq, self.nv
        return state_out[:, :nq], state_out[:, nq:nq + nv], state_out[:, nq + nv:], xpos

    def kinematics(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics of (num, nq) poses: (num, obs_dim) body positions (``xpos``, the world left
        out) and (num, nbody, 3) centres of mass of every body (``xipos``, the world included)."""
        m, num = self.model, qpos.shape[0]
        qpos = np.asarray(qpos, np.float64)
        xpos = np.empty((num, self.obs_dim))
        xipos = np.empty((num, m.nbody, 3))

        def chunk(d: mujoco.MjData, lo: int, hi: int) -> None:
            for i in range(lo, hi):
                d.qpos[:] = qpos[i]
                mujoco.mj_kinematics(m, d)
                xpos[i] = d.xpos[1:].reshape(-1)
                xipos[i] = d.xipos

        with self._lock:
            self._map(chunk, num)
        return xpos, xipos

    def __getstate__(self) -> dict:
        raise TypeError("CEngine holds threads and MuJoCo data: rebuild the env (chronogem.envs.make) instead")


def _shape(x: jax.Array, *tail: int) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct((x.shape[0], *tail), x.dtype)


def step_callback(engine: CEngine, qpos: jax.Array, qvel: jax.Array, warmstart: jax.Array,
                  ctrl: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """``engine.step`` from JAX (jittable): new qpos, qvel, warm start and body positions, in qpos's dtype."""
    out = (_shape(qpos, engine.nq), _shape(qpos, engine.nv), _shape(qpos, engine.nv), _shape(qpos, engine.obs_dim))
    dtype = np.dtype(qpos.dtype)  # fixed at trace time (a tracer's dtype read later may differ)

    def host(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(np.asarray(a, dtype=dtype) for a in engine.step(*(np.asarray(x) for x in arrays)))

    return jax.pure_callback(host, out, qpos, qvel, warmstart, ctrl.astype(qpos.dtype), vmap_method="sequential")


def kinematics_callback(engine: CEngine, qpos: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``engine.kinematics`` from JAX (jittable): (num, obs_dim) body positions, (num, nbody, 3) xipos."""
    out = (_shape(qpos, engine.obs_dim), _shape(qpos, engine.model.nbody, 3))
    dtype = np.dtype(qpos.dtype)

    def host(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return tuple(np.asarray(a, dtype=dtype) for a in engine.kinematics(np.asarray(q)))

    return jax.pure_callback(host, out, qpos, vmap_method="sequential")
