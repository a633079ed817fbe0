"""Contract tests over the env registry (the bodies on this CPU's default engine, MuJoCo C), plus MJX against
the MuJoCo C reference in float64 (tests/test_engines.py holds the two engines' contract)."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import NUM, CompiledEnv, compiled_env

from chronogem import envs
from chronogem.envs.core import State


def _actions(env: envs.Env, key: jax.Array, steps: int) -> np.ndarray:
    return np.asarray(
        jax.random.uniform(key, (steps, NUM, env.action_dim), jnp.float32, env.action_low, env.action_high)
    )


def test_unknown_env_and_override_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="unknown env 'pong'.*maze.*hopper.*humanoid"):
        envs.make("pong")
    with pytest.raises(TypeError, match="unknown override.*'wals'.*walls"):
        envs.make("maze", wals=())
    with pytest.raises(TypeError, match="unknown override.*'gravity'"):
        envs.make("hopper", gravity=0.0)
    with pytest.raises(ValueError, match=r"PhysicsOptions.integrator = 'leapfrog': must be one of 'euler'"):
        envs.make("hopper", integrator="leapfrog")
    with pytest.raises(ValueError, match="unknown env 'pong'.*maze"):
        envs.spec("pong")


def test_each_env_has_the_facts_its_spec_declares(any_env: CompiledEnv) -> None:
    """The per-env record the tools ask instead of an env's name: rooms with walls and room shares, a MuJoCo
    body to render (with a camera and gymnasium's reward), a root that moves along x only; a coverage grid
    with a positive cell; an eps range."""
    env = any_env.env
    spec = envs.spec(env.name)
    assert set(envs.SPECS) == set(envs.NAMES)
    assert spec.rooms == all(hasattr(env, a) for a in ("walls", "room_index", "free_cell_mask"))
    assert spec.body == hasattr(env, "mj_model") == (env.name in envs.BODY_NAMES)
    assert (spec.camera is not None) == spec.body and 0 < spec.eps_range[0] < spec.eps_range[1]
    assert (spec.gym_reward is not None) == spec.body  # gymnasium has a forward reward for every body here
    (x0, x1, y0, y1), cell = spec.grid
    assert x0 < x1 and y0 < y1 and cell > 0
    # a planar body's root slides along x and z only (its "rooty" is the pitch hinge); the others slide on y too
    assert spec.planar == (spec.body and "rootx" in env.coordinate_names and "root_y" not in env.coordinate_names)


def test_shapes_and_declared_sizes(any_env: CompiledEnv) -> None:
    env = any_env.env
    assert isinstance(env, envs.Env)
    s = any_env.reset(jax.random.key(0))
    assert s.obs.shape == (NUM, env.obs_dim) and s.num == NUM
    assert all(leaf.shape[0] == NUM for leaf in jax.tree_util.tree_leaves(s))
    assert env.action_low.shape == env.action_high.shape == (env.action_dim,)
    assert np.all(env.action_low < env.action_high)
    if envs.spec(env.name).body:
        assert env.obs_dim == 3 * len(env.body_names)
    s1 = any_env.step(s, _actions(env, jax.random.key(1), 1)[0])
    assert s1.obs.shape == (NUM, env.obs_dim)
    np.testing.assert_array_equal(env.observe(s1), s1.obs)
    assert env.root_xy(s1).shape == (NUM, 2) and env.torso_height(s1).shape == (NUM,)
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(s, jnp.zeros((NUM, env.action_dim + 1)))


def test_no_nan_and_never_terminates(any_env: CompiledEnv) -> None:
    """50 random steps stay finite and keep moving: no episode end, no frozen (terminated) state."""
    env = any_env.env
    s = any_env.reset(jax.random.key(2))
    assert not hasattr(s, "done")
    for t, a in enumerate(_actions(env, jax.random.key(3), 50)):
        s_next = any_env.step(s, a)
        if t >= 40:  # late in the run, bodies have fallen: they must still respond to actions
            assert not np.array_equal(np.asarray(s_next.obs), np.asarray(s.obs))
        s = s_next
    assert all(np.isfinite(np.asarray(leaf)).all() for leaf in jax.tree_util.tree_leaves(s))


def test_deterministic_for_a_key(any_env: CompiledEnv) -> None:
    env = any_env.env
    a = _actions(env, jax.random.key(5), 1)[0]
    s1 = any_env.step(any_env.reset(jax.random.key(4)), a)
    s2 = any_env.step(any_env.reset(jax.random.key(4)), a)
    for x, y in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_array_equal(x, y)
    if envs.spec(env.name).body:  # the bodies draw reset noise: another key, another start
        other = any_env.reset(jax.random.key(6))
        assert not np.array_equal(np.asarray(other.obs), np.asarray(any_env.reset(jax.random.key(4)).obs))


def test_out_of_bound_actions_are_clipped(any_env: CompiledEnv) -> None:
    env = any_env.env
    s = any_env.reset(jax.random.key(7))
    wild = 5.0 * _actions(env, jax.random.key(8), 1)[0] / np.maximum(env.action_high, 1e-6)
    clipped = np.clip(wild, env.action_low, env.action_high)
    np.testing.assert_array_equal(any_env.step(s, wild).obs, any_env.step(s, clipped).obs)


def test_replicate_and_take() -> None:
    phys = {"a": jnp.arange(3.0)[:, None] * jnp.ones((3, 2)), "b": jnp.arange(3)}
    s = State(physics=phys, obs=jnp.arange(6.0).reshape(3, 2))
    r = envs.replicate(s, 4)
    assert r.num == 12
    np.testing.assert_array_equal(r.physics["b"], np.repeat(np.arange(3), 4))  # copies adjacent
    np.testing.assert_array_equal(r.obs[4:8], np.tile(s.obs[1], (4, 1)))
    idx = jnp.array([2, 2, 0])
    t = envs.take(s, idx)
    np.testing.assert_array_equal(t.physics["b"], [2, 2, 0])
    np.testing.assert_array_equal(t.obs, np.asarray(s.obs)[[2, 2, 0]])
    # Branch then pick one copy of each parent: the original batch again.
    back = envs.take(r, jnp.arange(3) * 4 + 1)
    for x, y in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(s)):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError):
        envs.replicate(s, 0)


def test_replicate_take_work_on_body_states_under_jit() -> None:
    ce = compiled_env("hopper")
    s = ce.reset(jax.random.key(9))
    branched = jax.jit(lambda st: envs.take(envs.replicate(st, 3), jnp.arange(NUM) * 3))(s)
    for x, y in zip(jax.tree_util.tree_leaves(branched), jax.tree_util.tree_leaves(s)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name, chunk", [("maze", 4), ("maze", 5), ("maze", None), ("hopper", 3)])
def test_step_in_chunks_is_one_step(name: str, chunk: int | None) -> None:
    """Chunked stepping gives one call's rows: exact chunks, a remainder, no chunking; a body on MJX, whose
    chunk shapes may vectorise differently, to rounding."""
    env = envs.make(name, **({} if name == "maze" else {"engine": "mjx"}))
    s = envs.replicate(env.reset(jax.random.key(3), 5), 2)  # 10 states
    a = envs.uniform_actions(env, jax.random.key(4), s.num)
    whole = jax.jit(env.step)(s, a)
    chunked = jax.jit(lambda st, ac: envs.step_in_chunks(env, st, ac, chunk))(s, a)
    for x, y in zip(jax.tree_util.tree_leaves(chunked), jax.tree_util.tree_leaves(whole)):
        assert x.shape == y.shape
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="chunk >= 1"):
        envs.step_in_chunks(env, s, a, 0)


def test_bodies_stand_on_the_floor(body: CompiledEnv) -> None:
    """Dropping self-collision must keep floor contact: no body sinks through the ground."""
    env = body.env
    s = body.reset(jax.random.key(10))
    for a in _actions(env, jax.random.key(11), 50):
        s = body.step(s, a)
    z = np.asarray(s.obs).reshape(NUM, -1, 3)[..., 2]
    assert z.min() > -0.05, f"{env.name}: a body sank to z={z.min():.3f}"


def test_mjx_matches_mujoco_c_over_twenty_steps_in_float64() -> None:
    """20 hopper steps (480 physics steps with contacts) in float64: MJX reproduces MuJoCo C to 1e-6
    (measured 1.5e-7),
    so the tuned options compute the same physics in both engines. (In float32 the two drift apart
    chaotically over 20 steps; studies/mujoco_agreement.py records by how much for every body.)"""
    from chronogem.envs.locomotion import mujoco_rollout

    with jax.enable_x64(True):
        env = envs.make("hopper", engine="mjx")  # built inside x64 mode, so the model's arrays are float64 too
        s = env.reset(jax.random.key(14), NUM)
        s = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), s)
        acts = _actions(env, jax.random.key(15), 20).astype(np.float64)
        final, _ = jax.jit(lambda st, a: envs.rollout(env, st, a))(s, acts)
        assert final.obs.dtype == jnp.float64
        err = np.abs(np.asarray(final.obs) - mujoco_rollout(env, s.physics, acts)).max()
    assert err < 1e-6, f"hopper float64: MJX and MuJoCo C differ by {err:.2e}"


def test_intrinsic_coordinates_have_a_name_per_column_and_no_copies(any_env: CompiledEnv) -> None:
    """Coordinates with a density: one named column each, finite, and (unlike the bodies' observations, where
    bodies sit at fixed distances) no column a copy of another over random states."""
    env, state = any_env.env, any_env.reset(jax.random.key(3))
    state = any_env.step(state, envs.uniform_actions(env, jax.random.key(4), NUM))
    c = np.asarray(env.coordinates(state.physics))
    assert c.shape == (NUM, len(env.coordinate_names)) and np.isfinite(c).all()
    assert len(set(env.coordinate_names)) == len(env.coordinate_names)
    dup = [(i, j) for i in range(c.shape[1]) for j in range(i) if np.allclose(c[:, i], c[:, j])]
    assert not dup, [(env.coordinate_names[i], env.coordinate_names[j]) for i, j in dup]


def test_velocities_have_the_declared_width(any_env: CompiledEnv) -> None:
    """Declared width, finite, and for the bodies MuJoCo's generalised velocities (one per degree of freedom,
    so a free joint's six, not its seven position numbers); the maze has none (its point moves by its action
    alone)."""
    env, state = any_env.env, any_env.reset(jax.random.key(5))
    state = any_env.step(state, envs.uniform_actions(env, jax.random.key(6), NUM))
    v = np.asarray(env.velocities(state.physics))
    assert v.shape == (NUM, env.velocity_dim) and np.isfinite(v).all()
    if env.name == "maze":
        assert env.velocity_dim == 0
        return
    assert env.velocity_dim == env.mj_model.nv
    np.testing.assert_array_equal(v, np.asarray(state.physics["qvel"]))
    assert np.abs(v).max() > 0  # a random step moves the body


def test_a_batch_placed_over_several_cpu_devices_steps_as_one_device_does() -> None:
    """``batch_placement`` splits a batch over the CPU devices that chronogem's import asks JAX for (one per
    core), falls back to one device when they do not divide the batch, and a sharded maze step computes the
    one-device step's states (the maze's arithmetic is exact per row; the bodies agree to rounding)."""
    devices = jax.devices()
    one = envs.batch_placement(7, devices[:1])
    assert len(one.device_set) == 1 and len(envs.batch_placement(7, [devices[0]] * 1).device_set) == 1
    if len(devices) < 2:
        pytest.skip("one JAX device: chronogem asks for one per CPU core, and this machine has one")
    split = envs.batch_placement(2 * len(devices))
    assert split.device_set == set(devices)
    assert len(envs.batch_placement(2 * len(devices) + 1).device_set) == 1  # not divisible: one device
    env = envs.make("maze")
    state = env.reset(jax.random.key(0), 2 * len(devices))
    action = envs.uniform_actions(env, jax.random.key(1), 2 * len(devices))
    step = jax.jit(env.step)
    sharded = step(jax.device_put(state, split), jax.device_put(action, split))
    assert len(sharded.obs.sharding.device_set) == len(devices)
    np.testing.assert_array_equal(np.asarray(sharded.obs), np.asarray(step(state, action).obs))


def test_rotation_vectors_of_quaternions_closed_form() -> None:
    """The rotation vector of a quaternion is its axis times its angle, the same for q and -q."""
    from chronogem.envs.core import quat_to_rotvec

    rng = np.random.default_rng(0)
    axis = rng.normal(size=(64, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0, np.pi, size=64)
    q = np.concatenate([np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None] * axis], 1)
    for sign in (1.0, -1.0):
        np.testing.assert_allclose(np.asarray(quat_to_rotvec(jnp.asarray(sign * q))), axis * angle[:, None],
                                   atol=1e-5)
    np.testing.assert_allclose(np.asarray(quat_to_rotvec(jnp.asarray([[1.0, 0, 0, 0]]))), 0.0, atol=1e-7)


def test_importing_the_bodies_prints_nothing() -> None:
    """mujoco-mjx prints two "Failed to import warp" lines when mujoco.mjx is imported without Warp;
    chronogem's import of it drops them (chronogem/_quiet.py), and prints nothing else."""
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run([sys.executable, "-c", "import chronogem.envs.locomotion"], capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": root}, cwd=root, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Failed to import" not in done.stdout + done.stderr and done.stdout == ""
