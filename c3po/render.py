"""Pictures of the bodies: the frame closest to each goal with the goal overlaid in red (the paper's figure
"best frames"), and videos of a policy pursuing a sequence of goals.

Rendering is MuJoCo C's, offscreen: the physics states (``qpos``) that the JAX envs produce are copied into a
``mujoco.MjData`` of the same model and ``mj_kinematics`` places the bodies, so nothing here needs MJX or a
compilation. The goal is drawn as a ghost: after the scene of the current pose is built, the geoms of the
goal pose are appended to the same scene (``mjv_addGeoms`` from a second MjData) and repainted a
semi-transparent red, so one render shows both, with correct occlusion.

The OpenGL backend: ``MUJOCO_GL`` if it is set (egl, osmesa or glfw), else the first of EGL (a GPU's driver,
or Mesa's software EGL) and OSMesa (CPU) that can make a context, probed once per process in a subprocess
(a failed in-process attempt would pin PyOpenGL to the wrong platform for the rest of the process). When
none works the error names every backend tried and why. The context is created directly from the chosen
backend's ``GLContext``, so the choice holds even though ``import mujoco`` happened earlier with another
``MUJOCO_GL``.

Videos: ``.mp4`` through imageio (with imageio-ffmpeg) when installed, else through an ``ffmpeg`` binary on
the PATH; when neither exists the frames are written as an animated GIF (Pillow) beside the requested
path, with a warning, and the path actually written is returned. ``.gif`` always uses Pillow. Every file
is written to a temporary name and renamed.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import os
import shutil
import subprocess
import sys
import warnings
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
import torch

from c3po.goals import goal_distance
from c3po.imitation import pursue
from chronogem import envs, validate
from chronogem.files import atomic_write, save_png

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


# --------------------------------------------------------------------------------------------------------
# Backend selection
# --------------------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------------------


def tile(frames: Sequence[np.ndarray], columns: int, labels: Sequence[str] | None = None) -> np.ndarray:
    """Frames (each (H, W, 3)) laid out in a grid of ``columns`` (blank cells black), each with its label
    written in its top-left corner."""
    from PIL import Image, ImageDraw

    if not frames:
        raise ValueError("tile: no frames")
    h, w = frames[0].shape[:2]
    columns = max(1, min(columns, len(frames)))
    rows = -(-len(frames) // columns)
    grid = Image.new("RGB", (columns * w, rows * h))
    draw = ImageDraw.Draw(grid)
    for i, frame in enumerate(frames):
        x, y = (i % columns) * w, (i // columns) * h
        grid.paste(Image.fromarray(frame), (x, y))
        if labels is not None:
            draw.text((x + 4, y + 2), labels[i], fill=(255, 255, 255))
    return np.asarray(grid)


def write_video(path: str, frames: Sequence[np.ndarray] | np.ndarray, fps: float) -> str:
    """Write frames (T, H, W, 3) uint8 as a video at ``fps``; returns the path written (see the module
    docstring: an .mp4 without imageio-ffmpeg or ffmpeg becomes a .gif beside it, with a warning)."""
    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"write_video: frames must be (T, H, W, 3) uint8 with T >= 1, got {frames.shape}")
    root, ext = os.path.splitext(path)
    ext = ext.lower()
    if ext == ".mp4":
        writer = _mp4_writer()
        if writer is not None:
            atomic_write(path, lambda tmp: writer(tmp, frames, fps), ".mp4")
            return path
        warnings.warn(f"no mp4 writer here (pip install imageio imageio-ffmpeg, or put ffmpeg on the PATH): "
                      f"writing {root}.gif instead of {path}", stacklevel=2)
        path, ext = root + ".gif", ".gif"
    if ext != ".gif":
        raise ValueError(f"write_video: {path!r} must end in .mp4 or .gif")
    atomic_write(path, lambda tmp: _write_gif(tmp, frames, fps), ".gif")
    return path


def _write_gif(path: str, frames: np.ndarray, fps: float) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=max(20, int(round(1000.0 / fps))))


def _mp4_writer() -> Callable[[str, np.ndarray, float], None] | None:
    """A function writing frames as H.264 mp4, or None when neither imageio-ffmpeg nor ffmpeg is here."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (imageio's mp4 plugin)

        def write(path: str, frames: np.ndarray, fps: float) -> None:
            imageio.mimwrite(path, list(frames), fps=fps, format="FFMPEG", codec="libx264", macro_block_size=2)

        return write
    except ImportError:
        pass
    binary = shutil.which("ffmpeg")
    if binary is None:
        return None

    def write_ffmpeg(path: str, frames: np.ndarray, fps: float) -> None:
        t, h, w, _ = frames.shape
        # libx264 with yuv420p needs even sizes: pad by one black row/column where odd.
        cmd = [binary, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
               "-vcodec", "libx264", "-f", "mp4", path]
        subprocess.run(cmd, input=np.ascontiguousarray(frames).tobytes(), check=True)

    return write_ffmpeg


# --------------------------------------------------------------------------------------------------------
# The pictures
# --------------------------------------------------------------------------------------------------------


def goal_frames(env: Any, rollouts_qpos: np.ndarray, goals_qpos: np.ndarray, path: str | None = None,
                config: RenderConfig = RenderConfig(), columns: int = 4) -> dict[str, Any]:
    """The paper's figure: for each goal g, the frame of rollout g closest to goal g (C3PO's distance), with
    goal g's pose as a red ghost, tiled in a grid of ``columns``; written as a PNG to ``path`` if given.

    ``env`` is a body name or a Locomotion env; ``rollouts_qpos`` (G, T, nq) the rollouts' poses (e.g. the
    ``qpos`` of a policy's episode towards each goal, initial state included), ``goals_qpos`` (G, nq).
    Returns ``image`` (rows * H, columns * W, 3), ``frames`` (G, H, W, 3), ``step`` (G,) the chosen time
    steps and ``distance`` (G,) their distances to the goals."""
    rollouts_qpos = np.asarray(rollouts_qpos, np.float64)
    goals_qpos = np.asarray(goals_qpos, np.float64)
    if rollouts_qpos.ndim != 3 or goals_qpos.shape != (rollouts_qpos.shape[0], rollouts_qpos.shape[2]):
        raise ValueError(f"goal_frames: rollouts must be (G, T, nq) and goals (G, nq), got "
                         f"{rollouts_qpos.shape} and {goals_qpos.shape}")
    model = body_model(env)
    name = env if isinstance(env, str) else env.name
    step, distance = closest_frames(model, rollouts_qpos, goals_qpos)
    with Offscreen(model, config, name) as renderer:
        frames = np.stack([renderer.render(rollouts_qpos[g, t], goals_qpos[g]) for g, t in enumerate(step)])
    labels = [f"goal {g}: t={t}, d={d:.3g}" for g, (t, d) in enumerate(zip(step, distance))]
    image = tile(list(frames), columns, labels)
    if path is not None:
        save_png(path, image)
    return {"image": image, "frames": frames, "step": step, "distance": distance}


def render_video(env: Any, qpos: np.ndarray, path: str, ghost_qpos: np.ndarray | None = None,
                 fps: float | None = None, config: RenderConfig = RenderConfig()) -> str:
    """A video of poses ``qpos`` (T, nq), with ``ghost_qpos`` (T, nq) (e.g. the current target, or the
    demonstration at the same time) as the red ghost of each frame; the camera follows the body.
    ``fps`` defaults to real time (1 / the env's control step). Returns the path
    written (see ``write_video``)."""
    qpos = np.asarray(qpos, np.float64)
    if ghost_qpos is not None and np.shape(ghost_qpos) != qpos.shape:
        raise ValueError(f"render_video: ghost poses {np.shape(ghost_qpos)} must match the poses {qpos.shape}")
    model = body_model(env)
    name = env if isinstance(env, str) else env.name
    if fps is None:
        fps = 1.0 / control_dt(env)
    with Offscreen(model, config, name) as renderer:
        frames = [renderer.render(q, None if ghost_qpos is None else ghost_qpos[t]) for t, q in enumerate(qpos)]
    return write_video(path, frames, fps)


def policy_video(env: Any, policy: Callable, goals: dict[str, Any], path: str, seed: int = 0,
                 steps_per_goal: int = 64, eps: float | None = None, config: RenderConfig = RenderConfig(),
                 fps: float | None = None) -> str:
    """A video (mp4, or the GIF fallback) of a C3PO ``policy`` ((obs, goal) -> action, torch) pursuing goals
    in turn from the start of env seed ``seed`` of the Locomotion ``env``: each for ``steps_per_goal``
    steps, or less once within ``eps`` if given (``c3po.imitation.pursue``); the goal pursued is the red
    ghost. ``goals`` holds ``obs`` (K, obs_dim) and their poses ``qpos`` (K, nq), e.g. a dataset's ``obs``
    and ``physics["qpos"]``. Returns the path written."""

    if "obs" not in goals or "qpos" not in goals:
        raise ValueError("policy_video: goals must hold 'obs' (K, obs_dim) and 'qpos' (K, nq)")
    goals_obs = np.asarray(goals["obs"], np.float32)
    goals_qpos = np.asarray(goals["qpos"], np.float64)
    run = pursue(policy, env, goals_obs, steps=steps_per_goal * len(goals_obs), budget=steps_per_goal, eps=eps,
                 seeds=(seed,))
    target = np.concatenate([run.target[:1, 0], run.target[:, 0]])  # the goal pursued at each frame
    return render_video(env, run.qpos[:, 0], path, ghost_qpos=goals_qpos[target], fps=fps, config=config)


def policy_goal_frames(env: Any, policy: Callable, goals: dict[str, Any], path: str | None = None, steps: int = 128,
                       seed: int = 0, config: RenderConfig = RenderConfig(), columns: int = 4) -> dict[str, Any]:
    """``goal_frames`` for a C3PO ``policy`` ((obs, goal) -> action, torch): one episode of ``steps`` steps
    per goal from the start of env seed ``seed`` of the Locomotion ``env``, then the frame closest to each
    goal with the goal's pose as the red ghost. ``goals`` holds ``obs`` (G, obs_dim) and ``qpos`` (G, nq).
    Returns what ``goal_frames`` returns."""

    if "obs" not in goals or "qpos" not in goals:
        raise ValueError("policy_goal_frames: goals must hold 'obs' (G, obs_dim) and 'qpos' (G, nq)")
    goals_obs = np.asarray(goals["obs"], np.float32)
    rollouts = np.stack([pursue(policy, env, goals_obs[g : g + 1], steps=steps, budget=steps, seeds=(seed,)).qpos[:, 0]
                         for g in range(len(goals_obs))])  # (G, steps + 1, nq)
    return goal_frames(env, rollouts, np.asarray(goals["qpos"], np.float64), path, config, columns)
