"""The offscreen renderer of the bodies: which OpenGL backend (``MUJOCO_GL``, else the first of EGL and OSMesa
that makes a context, probed in a subprocess), the frame settings, the model of a body and its poses, and
``Offscreen``, which draws a pose with an optional goal ghost (see the package docstring)."""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import os
import subprocess
import sys
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
import torch

from c3po.goals import goal_distance
from chronogem import envs, validate

if TYPE_CHECKING:  # mujoco is imported where it is used: importing c3po must not load a renderer
    import mujoco

BACKENDS: tuple[str, ...] = ("egl", "osmesa")
"""Offscreen backends tried in order when MUJOCO_GL is not set."""

GHOST_RGBA = (1.0, 0.05, 0.05, 0.45)
"""Colour of the goal's ghost: red, semi-transparent."""

@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """How frames look."""

    width: int = 320
    """Frame width in pixels (>= 1)."""

    height: int = 240
    """Frame height in pixels (>= 1)."""

    ghost_rgba: tuple[float, float, float, float] = GHOST_RGBA
    """RGBA of the goal's ghost geoms, four numbers in [0, 1]."""

    azimuth: float = 90.0
    """Camera azimuth in degrees (90: looking along +y, so +x, the bodies' forward, points right)."""

    margin: float = 1.3
    """The camera backs off so that this many times the distance between the pose and the goal fits (> 0)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "width", "height")
        validate.require(self, "ghost_rgba", lambda v: len(v) == 4 and all(0.0 <= float(c) <= 1.0 for c in v),
                         "four numbers in [0, 1]")
        validate.finite(self, "azimuth")
        validate.positive(self, "margin")



_BACKEND_MODULES = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}
# Imports only mujoco's backend module (not this library, which would load JAX and torch) in the probe.
_PROBE = ("import importlib, sys\n"
          "ctx = importlib.import_module(sys.argv[1]).GLContext(8, 8)\nctx.make_current()\nctx.free()\n")


def probe_backend(name: str, timeout: float = 60.0) -> str | None:
    """Try to make an OpenGL context with backend ``name`` in a fresh Python process; None if it works,
    else the reason (the last line of the failure)."""
    if name not in _BACKEND_MODULES:
        return f"unknown backend (valid: {', '.join(_BACKEND_MODULES)})"
    env = dict(os.environ, MUJOCO_GL=name)
    env.pop("PYOPENGL_PLATFORM", None)  # each backend sets the platform it needs
    try:
        run = subprocess.run([sys.executable, "-c", _PROBE, _BACKEND_MODULES[name]], env=env, capture_output=True,
                             text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout:.0f} s"
    if run.returncode == 0:
        return None
    lines = [ln for ln in (run.stderr or run.stdout).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {run.returncode}"


def select_backend(environ: dict[str, str] | None = None, candidates: Sequence[str] = BACKENDS,
                   probe: Callable[[str], str | None] | None = None) -> str:
    """The OpenGL backend to render with: ``MUJOCO_GL`` from ``environ`` (default ``os.environ``) if set,
    else the first of ``candidates`` that ``probe`` (default ``probe_backend``) accepts. Raises
    RuntimeError naming every backend that was tried, with its reason, when none works."""
    environ = os.environ if environ is None else environ
    probe = probe or probe_backend
    forced = environ.get("MUJOCO_GL", "").strip().lower()
    tried = [forced] if forced else list(candidates)
    reasons = {}
    for name in tried:
        reason = probe(name)
        if reason is None:
            return name
        reasons[name] = reason
    detail = "; ".join(f"{n}: {r}" for n, r in reasons.items())
    if forced:
        raise RuntimeError(f"offscreen rendering: MUJOCO_GL={forced!r} cannot make an OpenGL context ({detail}). "
                           f"Unset MUJOCO_GL to try {' then '.join(b.upper() for b in candidates)}.")
    raise RuntimeError(
        f"offscreen rendering: no OpenGL backend works here ({detail}). Install one: EGL (a GPU driver, or "
        f"Mesa's software EGL: apt-get install libegl1 libgl1-mesa-dri) or OSMesa (apt-get install "
        f"libosmesa6), or set MUJOCO_GL to a backend that works.")


@functools.cache
def gl_backend() -> str:
    """``select_backend()``, decided once per process."""
    return select_backend()


def _context_class(name: str) -> type:
    """The GLContext class of a backend (importing it sets PYOPENGL_PLATFORM if unset)."""

    if name not in _BACKEND_MODULES:
        raise ValueError(f"unknown offscreen backend {name!r}; valid: {', '.join(_BACKEND_MODULES)}")
    return importlib.import_module(_BACKEND_MODULES[name]).GLContext


# --------------------------------------------------------------------------------------------------------
# Models and poses
# --------------------------------------------------------------------------------------------------------


def body_model(env: Any) -> "mujoco.MjModel":
    """The MuJoCo C model of a body: ``env`` is a registered body name or a ``Locomotion`` env (whose
    model, with its overrides, is copied). The maze has none."""
    import mujoco

    if isinstance(env, str):
        from chronogem.envs.locomotion import BODIES, build_model

        if env not in BODIES:
            raise ValueError(f"cannot render {env!r}: only the MuJoCo bodies have a model ({', '.join(BODIES)})")
        return build_model(BODIES[env])
    model = getattr(env, "mj_model", None)
    if not isinstance(model, mujoco.MjModel):
        raise ValueError(f"cannot render env {getattr(env, 'name', env)!r}: it has no MuJoCo model")
    return copy.copy(model)  # the renderer resizes its offscreen buffer: leave the env's model alone


def control_dt(env: Any) -> float:
    """Seconds of simulated time per env step of a body (a name, with its default config, or an env)."""
    if isinstance(env, str):
        from chronogem.envs.locomotion import BODIES

        c = BODIES[env]
        return float(body_model(env).opt.timestep) * c.frame_skip * c.action_repeat
    return float(env.control_dt)


def pose_points(model: "mujoco.MjModel", qpos: np.ndarray) -> np.ndarray:
    """(..., nbody - 1, 3) body positions of poses ``qpos`` (..., nq): what the env observes, from MuJoCo
    C's kinematics."""
    import mujoco

    qpos = np.asarray(qpos, np.float64)
    flat = qpos.reshape(-1, model.nq)
    data = mujoco.MjData(model)
    out = np.empty((flat.shape[0], model.nbody - 1, 3))
    for i, q in enumerate(flat):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[i] = data.xpos[1:]
    return out.reshape(*qpos.shape[:-1], model.nbody - 1, 3)


def closest_frames(model: "mujoco.MjModel", rollouts_qpos: np.ndarray,
                   goals_qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each goal g, the time step of rollout g closest to it under C3PO's distance (max over bodies of
    the squared distance) and that distance: rollouts (G, T, nq), goals (G, nq) -> (G,) int, (G,)."""


    points = torch.as_tensor(pose_points(model, rollouts_qpos))  # (G, T, B, 3)
    goal = torch.as_tensor(pose_points(model, goals_qpos))[:, None]  # (G, 1, B, 3)
    dist = goal_distance(points, goal.expand_as(points)).numpy()  # (G, T)
    best = dist.argmin(axis=1)
    return best, dist[np.arange(len(best)), best]


# --------------------------------------------------------------------------------------------------------
# The offscreen renderer
# --------------------------------------------------------------------------------------------------------


class Offscreen:
    """One OpenGL context and scene for one model: ``render(qpos, ghost_qpos)`` -> (H, W, 3) uint8.

    Use as a context manager (or call ``close``) to free the context."""

    def __init__(self, model: "mujoco.MjModel", config: RenderConfig = RenderConfig(), name: str = "",
                 backend: str | None = None):
        import mujoco

        self.model = model
        self.config = config
        self.backend = backend or gl_backend()
        # The offscreen buffer must hold the frame; its size is part of the model.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, config.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, config.height)
        self._ctx = _context_class(self.backend)(config.width, config.height)
        self._ctx.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=4 * model.ngeom + 100)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.azimuth = config.azimuth
        self._base_distance, self._cam.elevation = envs.spec(name).camera or (4.0, -15.0)
        self._data = mujoco.MjData(model)
        self._ghost = mujoco.MjData(model)
        self._viewport = mujoco.MjrRect(0, 0, config.width, config.height)
        self._rgb = np.empty((config.height, config.width, 3), np.uint8)
        self._root = 1  # the first body after the world: every body's root (torso)

    def __enter__(self) -> "Offscreen":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._ctx is not None:
            self._con.free()
            self._ctx.free()
            self._ctx = None

    def _place(self, data: "mujoco.MjData", qpos: np.ndarray) -> None:
        import mujoco

        data.qpos[:] = np.asarray(qpos, np.float64)
        mujoco.mj_kinematics(self.model, data)

    def render(self, qpos: np.ndarray, ghost_qpos: np.ndarray | None = None, lookat: np.ndarray | None = None,
               distance: float | None = None) -> np.ndarray:
        """(H, W, 3) uint8 frame of pose ``qpos`` (nq,), with pose ``ghost_qpos`` drawn as the red ghost if
        given. The camera looks at ``lookat`` (3,) if given, else midway between the two roots, from
        ``distance`` if given, else backing off to fit both."""
        import mujoco

        if self._ctx is None:
            raise RuntimeError("Offscreen.render after close()")
        self._place(self._data, qpos)
        roots = [self._data.xpos[self._root].copy()]
        if ghost_qpos is not None:
            self._place(self._ghost, ghost_qpos)
            roots.append(self._ghost.xpos[self._root].copy())
        spread = float(np.linalg.norm(roots[0] - roots[-1]))
        self._cam.lookat[:] = np.mean(roots, axis=0) if lookat is None else lookat
        self._cam.distance = self._base_distance + self.config.margin * spread if distance is None else distance
        self._ctx.make_current()
        mujoco.mjv_updateScene(self.model, self._data, self._opt, self._pert, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        if ghost_qpos is not None:
            first = self._scene.ngeom
            mujoco.mjv_addGeoms(self.model, self._ghost, self._opt, self._pert, mujoco.mjtCatBit.mjCAT_DYNAMIC,
                                self._scene)
            for i in range(first, self._scene.ngeom):
                g = self._scene.geoms[i]
                g.rgba[:] = self.config.ghost_rgba
                g.matid = -1  # no texture: a flat red
                g.transparent = 1
                g.castshadow = 0
                g.emission = 0.3
        mujoco.mjr_render(self._viewport, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._viewport, self._con)
        return np.flipud(self._rgb).copy()  # OpenGL's rows run bottom-up
