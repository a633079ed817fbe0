"""The bodies' two engines as one contract: MuJoCo C (``chronogem.envs.mujoco_c``, the CPU's default) and
MJX step the same model with the same pipeline, behind the same ``State``, so that every tool runs on either."""

from __future__ import annotations

import csv
import json
import os
import pickle
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from conftest import NUM, compiled_env

from chronogem import envs
from chronogem.envs.locomotion import mujoco_rollout

BODIES = list(envs.BODY_NAMES)


def _actions(env: envs.Env, key: jax.Array, steps: int, num: int = NUM) -> np.ndarray:
    return np.asarray(jax.random.uniform(key, (steps, num, env.action_dim), jnp.float32, env.action_low,
                                         env.action_high))


def test_the_cpu_default_is_mujoco_c_and_a_bad_engine_is_a_one_line_error() -> None:
    assert jax.default_backend() == "cpu"
    assert envs.make("hopper").engine == "mujoco" and envs.make("hopper", engine="mjx").engine == "mjx"
    assert envs.make("maze").engine == "jax"
    with pytest.raises(ValueError, match=r"^BodyConfig.engine = 'bullet': must be one of 'auto', 'mjx', 'mujoco'") as err:
        envs.make("hopper", engine="bullet")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="engine_threads"):
        envs.make("ant", engine_threads=-1)
    with pytest.raises(TypeError, match="unknown override.*'engine'"):
        envs.make("maze", engine="mujoco")  # the maze is JAX arithmetic: no engine to choose


def test_the_engine_is_not_part_of_a_records_identity() -> None:
    given = {"engine": "mujoco", "engine_threads": 2, "iterations": 4}
    assert envs.identity_overrides(given) == {"iterations": 4}
    assert envs.engine_overrides(given) == {"engine": "mujoco", "engine_threads": 2}
    assert envs.identity_overrides(None) == {} and set(envs.ENGINE_FIELDS) == {"engine", "engine_threads"}


@pytest.mark.parametrize("name", BODIES)
def test_engines_agree_over_two_steps(name: str) -> None:
    """Same model, states and actions: MJX (float32) and MuJoCo C agree on every body position within 1e-4
    after two steps (many physics steps each, through first contacts), as MJX and the reference did."""
    mjx_env, c_env = compiled_env(name, engine="mjx"), compiled_env(name)
    s = mjx_env.reset(jax.random.key(12))
    s_c = c_env.reset(jax.random.key(12))  # the same reset distribution, drawn by the same keys
    np.testing.assert_allclose(np.asarray(s_c.physics["qpos"]), np.asarray(s.physics["qpos"]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(s_c.obs), np.asarray(s.obs), atol=1e-5)
    acts = _actions(mjx_env.env, jax.random.key(13), 2)
    a, b = s, s
    for act in acts:
        a, b = mjx_env.step(a, act), c_env.step(b, act)
    err = np.abs(np.asarray(a.obs) - np.asarray(b.obs)).max()
    assert err < 1e-4, f"{name}: MJX and MuJoCo C differ by {err:.2e}"
    com = [np.asarray(e.env.center_of_mass(b.physics["qpos"])) for e in (mjx_env, c_env)]
    np.testing.assert_allclose(com[0], com[1], atol=1e-5)


@pytest.mark.parametrize("name", BODIES)
def test_mujoco_engine_is_the_reference_over_sixteen_steps(name: str) -> None:
    """The engine is MuJoCo C with the env's pipeline (clip, scale, hold, warm start carried): 16 steps
    from the same states equal the float64 reference (``mujoco_rollout``) to the rounding of the float32
    State between steps (within 1e-3; measured at most 2.4e-4, ant, and 1e-6 for the others)."""
    c_env = compiled_env(name)
    s = c_env.reset(jax.random.key(20))
    acts = _actions(c_env.env, jax.random.key(21), 16)
    final, _ = jax.jit(lambda st, a: envs.rollout(c_env.env, st, a))(s, acts)
    err = np.abs(np.asarray(final.obs) - mujoco_rollout(c_env.env, s.physics, acts)).max()
    assert err < 1e-3, f"{name}: the engine and the reference differ by {err:.2e}"


@pytest.fixture
def x64():
    """JAX in float64 for the test, set process-wide (``jax.enable_x64`` as a context is thread-local, and
    the engine's callback runs on XLA's threads); restored after."""
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


def test_in_float64_the_engine_equals_the_reference_and_mjx_on_hopper(x64) -> None:
    """In float64 nothing is rounded between steps: 16 steps of the engine equal MuJoCo C's reference to
    1e-12 (the same arithmetic), and hopper's MJX to 1e-6 (measured 1e-15; walker2d, halfcheetah and ant part
    at a contact after 4 to 7 steps, by 1e-4 to 4e-2 at step 16: docs/environments.md)."""
    for name in ("hopper", "walker2d", "ant"):
        env = envs.make(name)
        s = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), env.reset(jax.random.key(14), NUM))
        acts = _actions(env, jax.random.key(15), 16).astype(np.float64)
        final, _ = jax.jit(lambda st, a: envs.rollout(env, st, a))(s, acts)
        assert final.obs.dtype == jnp.float64 and final.physics["qacc_warmstart"].dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(final.obs), mujoco_rollout(env, s.physics, acts), atol=1e-12)
        if name == "hopper":
            mjx_env = envs.make(name, engine="mjx")
            mjx_final, _ = jax.jit(lambda st, a: envs.rollout(mjx_env, st, a))(s, acts)
            err = np.abs(np.asarray(mjx_final.obs) - np.asarray(final.obs)).max()
            assert err < 1e-6, f"hopper float64: MJX and MuJoCo C differ by {err:.2e}"


def test_state_round_trip_and_threads_on_the_mujoco_engine() -> None:
    """ChronoGEM's branching on the C engine's State: a replicated batch steps every copy exactly as its
    original, ``take`` picks rows exactly, and the result does not depend on how many threads stepped it
    (every state is stepped on its own, in float64, whichever thread takes it)."""
    body = compiled_env("walker2d")
    env = body.env
    s = body.reset(jax.random.key(3))
    acts = _actions(env, jax.random.key(4), 1, 3 * NUM)[0]
    rep = envs.replicate(s, 3)
    stepped = body.step(rep, acts)
    for copy in range(3):
        one = body.step(s, acts[copy::3])
        for k in ("qpos", "qvel", "qacc_warmstart"):
            np.testing.assert_array_equal(np.asarray(stepped.physics[k][copy::3]), np.asarray(one.physics[k]))
    idx = jnp.asarray([5, 0, 5, 11])
    picked = envs.take(stepped, idx)
    np.testing.assert_array_equal(np.asarray(picked.obs), np.asarray(stepped.obs)[np.asarray(idx)])
    for threads in (1, 3, 7):
        other = envs.make("walker2d", engine_threads=threads)
        assert other._c.threads == threads
        np.testing.assert_array_equal(np.asarray(jax.jit(other.step)(rep, acts).obs), np.asarray(stepped.obs))
    with pytest.raises(TypeError, match="rebuild the env"):
        pickle.dumps(env._c)


def test_a_chronogem_run_on_the_mujoco_engine_replays_exactly(tmp_path) -> None:
    from chronogem.cli import main
    from chronogem.dataset import load_goals
    from chronogem.explorer import Explorer, ExplorerConfig, replay

    env = compiled_env("hopper").env
    cfg = ExplorerConfig(num_states=8, branching=2, horizon=4, seed=0, lr=1e-3, batch_size=256,
                         density_hparams=(("hidden_features", 16), ("num_layers", 2)))
    res = Explorer(env, cfg).run(progress=False)
    for i in (0, 5):  # re-simulated from the recorded ancestry: the same arithmetic, so the same bits
        np.testing.assert_array_equal(np.asarray(replay(env, res, i).obs[0]), np.asarray(res.states.obs[i]))
    out = os.path.join(tmp_path, "explore")
    assert main(["explore", "--env", "hopper", "--num-states", "8", "--branching", "2", "--horizon", "3",
                 "--density-hparams", "hidden_features=16,num_layers=2", "--env-overrides", "engine=mujoco",
                 "--no-progress", "--out", out]) == 0
    summary = json.load(open(os.path.join(out, "summary.json")))
    goals = load_goals(os.path.join(out, "goals.npz"))
    assert summary["engine"] == "mujoco" and goals.meta["extra"]["engine"] == "mujoco"
    assert goals.meta["env_overrides"] == {}  # the engine is not part of the goal set's identity


def test_a_c3po_run_on_the_mujoco_engine_resumes_exactly(tmp_path) -> None:
    """C3PO at the suite's small sizes on hopper's C engine: a run cut by Ctrl-C and resumed equals one
    straight run, and the run records its engine (config.json) but not in its env's overrides."""
    from c3po.config import c3po_config
    from c3po.train import Trainer
    from chronogem import dataset

    env = compiled_env("hopper").env
    state = jax.jit(env.reset, static_argnums=1)(jax.random.key(0), 80)
    for a in _actions(env, jax.random.key(1), 3, 80):
        state = jax.jit(env.step)(state, a)
    goals = os.path.join(tmp_path, "goals.npz")
    dataset.save_goals(goals, env="hopper", obs=state.obs, physics={"qpos": state.physics["qpos"]}, method="test",
                       config={}, seed=0, interactions=240, env_overrides={"engine": "mujoco"})
    tiny = c3po_config(total_env_steps=160, num_envs=8, episode_length=10, batch_size=32, lr=1e-3, hidden=(32, 32),
                       learning_starts=32, buffer_size=400, updates_per_step=1.0, num_train_goals=64,
                       num_eval_goals=16, eval_every=80, log_every=40, checkpoint_every=80, tensorboard=False)
    straight = Trainer("hopper", goals, os.path.join(tmp_path, "straight"), tiny, env_overrides={"engine": "mujoco"})
    straight.run(progress=False)
    assert straight.env.engine == "mujoco"

    def ctrl_c_at_80(record, trainer):
        if record["env_steps"] == 80:
            os.kill(os.getpid(), signal.SIGINT)

    out = os.path.join(tmp_path, "resumed")
    first = Trainer("hopper", goals, out, tiny)
    first.run(progress=False, callback=ctrl_c_at_80)
    assert first.interrupted and first.env_steps == 80
    second = Trainer("hopper", goals, out, tiny, resume=True)
    second.run(progress=False)
    for a, b in ((straight.sac.actor, second.sac.actor), (straight.sac.critic, second.sac.critic)):
        for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
            assert torch.equal(x, y), k
    config = json.load(open(os.path.join(out, "config.json")))
    assert config["engine"] == "mujoco" and config["env_overrides"] == {}
    rows = list(csv.DictReader(open(os.path.join(out, "metrics.csv"))))
    assert int(float(rows[-1]["env_steps"])) == 160 and np.isfinite(float(rows[-1]["critic_loss"]))


def test_the_collector_steps_the_mujoco_engine_on_a_worker_thread_with_the_same_results() -> None:
    """JAX runs a step that calls back into Python before the call returns, so the collector hands MuJoCo
    C's step (and the fresh draw for envs that end) to a worker thread, for torch to update meanwhile: the
    batches are those of stepping on the calling thread, bit for bit, and the batch stays on one device."""
    from chronogem.agents import Collector, EnvTask, uniform_policy

    env = compiled_env("hopper").env
    task = EnvTask(env, lambda obs, action, next_obs: next_obs[:, 0] - obs[:, 0])
    threaded, inline = (Collector(task, 6, 3, jax.random.key(7)) for _ in range(2))
    assert threaded._worker is not None and len(threaded.placement.device_set) == 1
    inline._worker = None  # the MJX path: the step dispatched from the calling thread
    ended = 0
    for _ in range(7):  # through two episode ends (episode_length 3): fresh states drawn and kept
        torch.manual_seed(0)
        a = threaded.collect(uniform_policy(env.action_low, env.action_high))
        torch.manual_seed(0)
        b = inline.collect(uniform_policy(env.action_low, env.action_high))
        for k in a:
            assert torch.equal(a[k], b[k]), k
        ended += int(a["done"].sum())
    assert ended == 2 * 6  # every env ended twice
    np.testing.assert_array_equal(np.asarray(threaded.state.obs), np.asarray(inline.state.obs))
