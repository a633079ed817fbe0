"""The MJX bodies (hopper, walker2d, halfcheetah, ant, humanoid), built from gymnasium's MJCF assets.

The assets are loaded as shipped, then changed in code, on the ``MjModel``, before ``mjx.put_model``:

- the paper's changes: action scaling (0.1 hopper and walker2d, 0.01 halfcheetah, 1 ant and humanoid),
  an action repeat of 6 for hopper and walker2d on top of gymnasium's frame skip, and no termination;
- speed options (``PhysicsOptions``): semi-implicit Euler instead of RK4, Newton with 1 iteration and 4
  line-search iterations, Euler damping off, and no body-body (self) collision; and, for the 3-D bodies
  (ant, humanoid), elliptic friction cones so that MJX and MuJoCo C compute the same contact forces. Every body keeps its
  contacts with the floor. Set a field to ``None`` to keep the asset's own value;
  ``PhysicsOptions.as_shipped()`` keeps them all (humanoid's PGS solver, which MJX lacks, becomes Newton
  there, which MuJoCo's documentation recommends anyway).

MJX and MuJoCo C then simulate the same model: ``mujoco_rollout`` replays a batch on MuJoCo C so tests can
check the tuned MJX physics against the reference engine.

The physics state kept between steps is ``qpos``, ``qvel`` and ``qacc_warmstart`` (the solver's warm
start, which matters with a single Newton iteration); everything else in ``mjx.Data`` is recomputed by
``mjx.step``, so a State stays small enough to branch and resample 2^19 of them.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from chronogem import validate
from chronogem._quiet import import_mjx
from chronogem.envs.core import State, clip_actions, quat_to_rotvec
from chronogem.envs.mujoco_c import CEngine, kinematics_callback, step_callback

mjx = import_mjx()

NoiseKind = Literal["uniform", "normal"]

_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}


@dataclasses.dataclass(frozen=True)
class PhysicsOptions:
    """Simulator options applied to the asset; ``None`` keeps the asset's own value."""

    integrator: str | None = "euler"
    """One of "euler", "rk4", "implicitfast". RK4 costs four forward passes per step."""

    solver: str | None = "newton"
    """Constraint solver, "newton" or "cg" (MJX has no PGS)."""

    iterations: int | None = 1
    """Constraint-solver iterations per physics step (>= 1). MJX unrolls the solver's while loop on the GPU
    as long as any batch element has not converged, so this bounds the worst element."""

    ls_iterations: int | None = 4
    """Line-search iterations per solver iteration (>= 1)."""

    eulerdamp: bool | None = False
    """Implicit integration of joint damping in the Euler integrator (a second factorisation of the mass
    matrix per step); only matters with "euler"."""

    self_collision: bool | None = False
    """Body-body contacts. False keeps only contacts with world geoms (the floor): every body still
    stands on the floor, but limbs may pass through each other."""

    cone: str | None = None
    """Friction cone, "pyramidal" or "elliptic". MJX and MuJoCo C orient the tangent frame of a 3-D
    capsule-plane contact differently, which rotates a pyramidal cone and makes the two engines
    disagree (by 1e-2 within two ant steps); an elliptic cone with equal tangential friction is
    rotation-invariant, so the engines agree again. The 2-D bodies are unaffected."""

    def __post_init__(self) -> None:
        for name, choices in (("integrator", _INTEGRATORS), ("solver", _SOLVERS), ("cone", _CONES)):
            if getattr(self, name) is not None:
                validate.one_of(self, name, sorted(choices))
        for name in ("iterations", "ls_iterations"):
            if getattr(self, name) is not None:
                validate.integer_at_least(self, 1, name)
        for name in ("eulerdamp", "self_collision"):
            if getattr(self, name) is not None:
                validate.boolean(self, name)

    @staticmethod
    def as_shipped() -> "PhysicsOptions":
        """The asset's own options (humanoid's PGS becomes Newton, see the module docstring)."""
        return PhysicsOptions(None, None, None, None, None, None, None)


@dataclasses.dataclass(frozen=True)
class BodyConfig:
    """One body: its asset, the paper's modifications, gymnasium's reset noise, and physics options."""

    asset: str
    """File name under gymnasium/envs/mujoco/assets."""

    frame_skip: int
    """Physics steps per gymnasium control step (gymnasium's value for this body; >= 1)."""

    action_repeat: int = 1
    """Control steps per env step with the action held (the paper: 6 for hopper and walker2d; >= 1)."""

    action_scale: float = 1.0
    """Multiplier (> 0) from the action (in the actuators' ctrlrange) to the control actually applied."""

    qpos_noise: float = 0.0
    """Scale (>= 0) of the noise added to the initial qpos at reset."""

    qpos_noise_kind: NoiseKind = "uniform"
    """"uniform" draws U(-scale, scale); "normal" draws scale * N(0, 1)."""

    qvel_noise: float = 0.0
    """Scale (>= 0) of the noise on the initial qvel (zero velocity otherwise)."""

    qvel_noise_kind: NoiseKind = "uniform"
    """As ``qpos_noise_kind``, for qvel."""

    torso: str = "torso"
    """Name of the body whose height and ground position the metrics use."""

    physics: PhysicsOptions = PhysicsOptions()
    """Simulator options (see ``PhysicsOptions``)."""

    engine: str = "auto"
    """What steps the model (``ENGINES``): "mjx" (XLA-compiled, for a GPU), "mujoco" (MuJoCo C on a pool of
    threads, ``chronogem.envs.mujoco_c``), or "auto": MJX where JAX computes on a GPU, MuJoCo C where it
    computes on the CPU. Both step the same model to float rounding; a goal set made on one is a goal set
    of the other (the engine is not recorded as one of its overrides)."""

    engine_threads: int = 0
    """MuJoCo C's threads (>= 0; 0: one per CPU this process may use). They run while XLA and torch wait
    for the step, so one per core does not oversubscribe."""

    def __post_init__(self) -> None:
        for name in ("asset", "torso"):
            validate.require(self, name, lambda v: isinstance(v, str) and v != "", "a non-empty name")
        validate.integer_at_least(self, 1, "frame_skip", "action_repeat")
        validate.positive(self, "action_scale")
        validate.at_least(self, 0.0, "qpos_noise", "qvel_noise")
        validate.one_of(self, "qpos_noise_kind", ("uniform", "normal"))
        validate.one_of(self, "qvel_noise_kind", ("uniform", "normal"))
        validate.instance(self, "physics", PhysicsOptions)
        validate.one_of(self, "engine", ("auto",) + ENGINES)
        validate.integer_at_least(self, 0, "engine_threads")


ENGINES = ("mjx", "mujoco")
"""The engines a body can step on (``BodyConfig.engine``)."""

def resolve_engine(engine: str) -> str:
    """The engine that "auto" means here (MJX on a GPU, MuJoCo C on the CPU), or ``engine`` itself."""
    if engine == "auto":
        return "mjx" if jax.default_backend() != "cpu" else "mujoco"
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of auto, {', '.join(ENGINES)}, got {engine!r}")
    return engine


BODIES: dict[str, BodyConfig] = {
    "hopper": BodyConfig("hopper.xml", frame_skip=4, action_repeat=6, action_scale=0.1,
                         qpos_noise=5e-3, qvel_noise=5e-3),
    "walker2d": BodyConfig("walker2d_v5.xml", frame_skip=4, action_repeat=6, action_scale=0.1,
                           qpos_noise=5e-3, qvel_noise=5e-3),
    "halfcheetah": BodyConfig("half_cheetah.xml", frame_skip=5, action_scale=0.01,
                              qpos_noise=0.1, qvel_noise=0.1, qvel_noise_kind="normal"),
    "ant": BodyConfig("ant.xml", frame_skip=5, action_scale=1.0,
                      qpos_noise=0.1, qvel_noise=0.1, qvel_noise_kind="normal",
                      physics=PhysicsOptions(cone="elliptic")),
    "humanoid": BodyConfig("humanoid.xml", frame_skip=5, action_scale=1.0,
                           qpos_noise=1e-2, qvel_noise=1e-2, physics=PhysicsOptions(cone="elliptic")),
}


def asset_path(asset: str) -> str:
    """Absolute path of one of gymnasium's MuJoCo assets."""
    import gymnasium

    path = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", asset)
    if not os.path.exists(path):
        raise FileNotFoundError(f"gymnasium asset {asset!r} not found at {path}")
    return path


def apply_physics_options(model: mujoco.MjModel, options: PhysicsOptions) -> mujoco.MjModel:
    """Change ``model`` in place to use ``options``; returns it."""
    opt = model.opt  # the names are valid: PhysicsOptions checks them when it is built
    if options.integrator is not None:
        opt.integrator = _INTEGRATORS[options.integrator]
    if options.solver is not None:
        opt.solver = _SOLVERS[options.solver]
    elif opt.solver == mujoco.mjtSolver.mjSOL_PGS:
        opt.solver = mujoco.mjtSolver.mjSOL_NEWTON  # MJX has no PGS
    if options.cone is not None:
        opt.cone = _CONES[options.cone]
    if options.iterations is not None:
        opt.iterations = options.iterations
    if options.ls_iterations is not None:
        opt.ls_iterations = options.ls_iterations
    if options.eulerdamp is not None:
        if options.eulerdamp:
            opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
        else:
            opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    if options.self_collision is False:
        _drop_self_collision(model)
    return model


def _drop_self_collision(model: mujoco.MjModel) -> None:
    """Keep contacts between the bodies and the world's geoms (the floor), drop body-body ones.

    A body geom that collided with some world geom gets contype = the world geoms' conaffinity bits and
    conaffinity = 0: it still meets the floor (its contype matches the floor's conaffinity) but no other
    body geom (whose conaffinity is now 0, and whose contype meets this one's zero conaffinity)."""
    world = np.flatnonzero(model.geom_bodyid == 0)
    world_affinity = int(np.bitwise_or.reduce(model.geom_conaffinity[world])) if world.size else 0
    for g in np.flatnonzero(model.geom_bodyid != 0):
        touches_world = any(
            (model.geom_contype[g] & model.geom_conaffinity[w]) or (model.geom_contype[w] & model.geom_conaffinity[g])
            for w in world
        )
        if touches_world and world_affinity == 0:
            raise ValueError("cannot drop self-collision: the world geoms have no conaffinity bit to keep")
        model.geom_contype[g] = world_affinity if touches_world else 0
        model.geom_conaffinity[g] = 0


def body_obs_dim(model: mujoco.MjModel) -> int:
    """The observation width of a body: (x, y, z) of every body but the world."""
    return 3 * (model.nbody - 1)


@functools.lru_cache(maxsize=None)
def asset_obs_dim(asset: str) -> int:
    """``body_obs_dim`` of one of gymnasium's assets, read from its MJCF (MuJoCo C only, nothing for MJX)."""
    return body_obs_dim(mujoco.MjModel.from_xml_path(asset_path(asset)))


def build_model(config: BodyConfig) -> mujoco.MjModel:
    """The MuJoCo C model of a body with its physics options applied (the same model MJX runs)."""
    model = mujoco.MjModel.from_xml_path(asset_path(config.asset))
    return apply_physics_options(model, config.physics)


def _joint_coordinates(m: mujoco.MjModel) -> tuple[list[tuple[int, int]], tuple[str, ...]]:
    """(joint type, qpos address) of every joint, and the names of the coordinates they give."""
    joints, names = [], []
    for j in range(m.njnt):
        kind, adr = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
        joints.append((kind, adr))
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            names += [f"{name}_{a}" for a in ("x", "y", "z", "rx", "ry", "rz")]
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            names += [f"{name}_{a}" for a in ("rx", "ry", "rz")]
        else:
            names.append(name)
    return joints, tuple(names)


class Locomotion:
    """A batched MJX body (see module docstring). Observations are the (x, y, z) of every body but the
    world, in model order, flattened: (num, 3 * (nbody - 1))."""

    def __init__(self, name: str, config: BodyConfig):
        self.name = name
        self.config = config
        self.mj_model = build_model(config)
        self.mjx_model = mjx.put_model(self.mj_model)
        self._data0 = mjx.make_data(self.mjx_model)
        m = self.mj_model
        self.body_names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, m.nbody))
        self.obs_dim = body_obs_dim(m)
        self.action_dim = m.nu
        self.action_low = m.actuator_ctrlrange[:, 0].astype(np.float32).copy()
        self.action_high = m.actuator_ctrlrange[:, 1].astype(np.float32).copy()
        torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, config.torso)
        if torso < 1:
            raise ValueError(f"{name}: no body named {config.torso!r}")
        self._torso_col = 3 * (torso - 1)
        self.n_substeps = config.frame_skip * config.action_repeat
        self.control_dt = float(m.opt.timestep) * self.n_substeps
        self._joints, self.coordinate_names = _joint_coordinates(m)
        self.velocity_dim = m.nv
        self.engine = resolve_engine(config.engine)
        """The engine that steps this body: "mjx" or "mujoco" (``BodyConfig.engine`` resolved)."""
        self.splits_batch = self.engine == "mjx"
        """Whether a batch should be split over the host's devices (XLA runs one computation on one core);
        MuJoCo C spreads a batch over its own threads instead."""
        if self.engine == "mjx":
            self.mjx_model = mjx.put_model(m)
            self._data0 = mjx.make_data(self.mjx_model)
        else:
            self._c = CEngine(m, self.n_substeps, config.engine_threads or _available_cpus())

    # -- physics of one (unbatched) state; the public methods vmap these --------------------------------
    def _finish(self, d: mjx.Data) -> tuple[dict, jax.Array]:
        d = mjx.kinematics(self.mjx_model, d)  # xpos of the *new* qpos (mjx.step leaves it one step stale)
        physics = {"qpos": d.qpos, "qvel": d.qvel, "qacc_warmstart": d.qacc_warmstart}
        return physics, d.xpos[1:].reshape(-1)

    def _reset_pose(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """gymnasium's reset noise around the model's qpos0: one state's qpos and qvel (both engines)."""
        key_qpos, key_qvel = jax.random.split(key)
        c = self.config
        qpos0 = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        qpos = qpos0 + _noise(key_qpos, qpos0.shape, c.qpos_noise, c.qpos_noise_kind)
        qvel = _noise(key_qvel, (self.mj_model.nv,), c.qvel_noise, c.qvel_noise_kind)
        return qpos, qvel

    def _reset_one(self, key: jax.Array) -> tuple[dict, jax.Array]:
        qpos, qvel = self._reset_pose(key)
        return self._finish(self._data0.replace(qpos=qpos, qvel=qvel))

    def _step_one(self, physics: dict, ctrl: jax.Array) -> tuple[dict, jax.Array]:
        d = self._data0.replace(
            qpos=physics["qpos"], qvel=physics["qvel"], qacc_warmstart=physics["qacc_warmstart"], ctrl=ctrl
        )
        d = jax.lax.fori_loop(0, self.n_substeps, lambda _, dd: mjx.step(self.mjx_model, dd), d)
        return self._finish(d)

    # -- the batched Env interface --------------------------------------------------------------------
    def _unit_quaternions(self, qpos: jax.Array) -> jax.Array:
        """(num, nq) ``qpos`` with every free and ball joint's quaternion scaled to unit length (the reset
        noise moves them off the sphere; MJX's kinematics and MuJoCo's integrator put them back)."""
        for kind, adr in self._joints:
            start = adr + 3 if kind == mujoco.mjtJoint.mjJNT_FREE else adr
            if kind in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
                quat = qpos[:, start:start + 4]
                qpos = qpos.at[:, start:start + 4].set(quat / jnp.linalg.norm(quat, axis=1, keepdims=True))
        return qpos

    def reset(self, key: jax.Array, num: int) -> State:
        keys = jax.random.split(key, num)
        if self.engine == "mjx":
            physics, obs = jax.vmap(self._reset_one)(keys)
            return State(physics=physics, obs=obs)
        qpos, qvel = jax.vmap(self._reset_pose)(keys)
        qpos = self._unit_quaternions(qpos)  # as MJX's kinematics leaves a reset's qpos
        obs, _ = kinematics_callback(self._c, qpos)
        physics = {"qpos": qpos, "qvel": qvel, "qacc_warmstart": jnp.zeros_like(qvel)}  # MJX's make_data: zeros
        return State(physics=physics, obs=obs)

    def step(self, state: State, action: jax.Array) -> State:
        ctrl = clip_actions(self, action) * self.config.action_scale
        if self.engine == "mjx":
            physics, obs = jax.vmap(self._step_one)(state.physics, ctrl)
            return State(physics=physics, obs=obs)
        p = state.physics
        qpos, qvel, warmstart, obs = step_callback(self._c, p["qpos"], p["qvel"], p["qacc_warmstart"], ctrl)
        return State(physics={"qpos": qpos, "qvel": qvel, "qacc_warmstart": warmstart}, obs=obs)

    def observe(self, state: State) -> jax.Array:
        return state.obs

    def root_xy(self, state: State) -> jax.Array:
        return state.obs[:, self._torso_col : self._torso_col + 2]

    def torso_height(self, state: State) -> jax.Array:
        return state.obs[:, self._torso_col + 2]

    def coordinates(self, physics: dict) -> jax.Array:
        """(num, d) generalised positions: slide and hinge joints as they are, a free joint's position and
        a free or ball joint's orientation as a rotation vector (3 numbers, not a 4-number quaternion)."""
        q = jnp.asarray(physics["qpos"])
        parts = []
        for kind, adr in self._joints:
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                parts += [q[:, adr:adr + 3], quat_to_rotvec(q[:, adr + 3:adr + 7])]
            elif kind == mujoco.mjtJoint.mjJNT_BALL:
                parts.append(quat_to_rotvec(q[:, adr:adr + 4]))
            else:
                parts.append(q[:, adr:adr + 1])
        return jnp.concatenate(parts, axis=1)

    def velocities(self, physics: dict) -> jax.Array:
        """(num, nv) MuJoCo's generalised velocities (a free joint: linear, then angular)."""
        return jnp.asarray(physics["qvel"])

    def center_of_mass(self, qpos: jax.Array) -> jax.Array:
        """(num, 3) the centre of mass of the whole body at poses ``qpos`` (num, nq): the mass-weighted mean
        of the bodies' own centres of mass (MuJoCo's ``xipos``) after forward kinematics. Gymnasium's
        humanoid rewards the x velocity of this point."""
        if self.engine == "mujoco":
            qpos = jnp.asarray(qpos)
            _, xipos = kinematics_callback(self._c, qpos)  # (num, nbody, 3)
            mass = jnp.asarray(self.mj_model.body_mass, qpos.dtype)
            return (mass[:, None] * xipos).sum(1) / mass.sum()
        mass = self.mjx_model.body_mass  # (nbody,), the world body weighs 0

        def one(q: jax.Array) -> jax.Array:
            d = mjx.kinematics(self.mjx_model, self._data0.replace(qpos=q))
            return (mass[:, None] * d.xipos).sum(0) / mass.sum()

        return jax.vmap(one)(qpos)


def _available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _noise(key: jax.Array, shape: tuple[int, ...], scale: float, kind: NoiseKind) -> jax.Array:
    if kind == "uniform":
        return jax.random.uniform(key, shape, jnp.float32, -scale, scale)
    if kind == "normal":
        return scale * jax.random.normal(key, shape, jnp.float32)
    raise ValueError(f"noise kind must be 'uniform' or 'normal', got {kind!r}")


def mujoco_rollout(env: Locomotion, physics: dict, actions: np.ndarray) -> np.ndarray:
    """Replay ``actions`` (T, num, action_dim) from a batch of physics states on MuJoCo C (float64), with
    exactly the env's control pipeline (clip, scale, hold for ``n_substeps`` physics steps). Returns the
    body positions after the last step as observations, (num, obs_dim). The reference for MJX."""
    m = env.mj_model
    physics = {k: np.asarray(v, np.float64) for k, v in physics.items()}
    actions = np.asarray(actions, np.float64)
    out = np.empty((actions.shape[1], env.obs_dim))
    d = mujoco.MjData(m)
    for i in range(actions.shape[1]):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = physics["qpos"][i]
        d.qvel[:] = physics["qvel"][i]
        d.qacc_warmstart[:] = physics["qacc_warmstart"][i]
        for a in actions[:, i]:
            d.ctrl[:] = np.clip(a, env.action_low, env.action_high) * env.config.action_scale
            for _ in range(env.n_substeps):
                mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        out[i] = d.xpos[1:].reshape(-1)
    return out
