"""The pictures: the frame closest to each goal with the goal's ghost (the paper's "best frames"), a video of
a pose sequence, and a policy pursuing goals, drawn as frames or as a video."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from c3po.pursuit import pursue
from chronogem.files import save_png

if TYPE_CHECKING:  # mujoco is imported where it is used: importing c3po must not load a renderer
    pass

from c3po.render.backend import RenderConfig, Offscreen, body_model, closest_frames, control_dt
from c3po.render.video import tile, write_video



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
    steps, or less once within ``eps`` if given (``c3po.pursuit.pursue``); the goal pursued is the red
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
