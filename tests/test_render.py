"""Pictures of the bodies (c3po.render): the backend error names what it tried, the goal-frame grid has the
right size and its red ghost is where the goal differs, videos and their GIF fallback, and ``c3po render``
end to end."""

from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest
import torch

from c3po import pursuit, render
from chronogem import envs
from c3po_files import backend, hopper, parser, write_policy  # noqa: F401  (fixtures)


# --------------------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------------------


def test_backend_errors_name_what_was_tried() -> None:
    with pytest.raises(RuntimeError, match=r"egl: no EGL.*osmesa: no OSMesa"):
        render.select_backend({}, probe=lambda name: f"no {name.upper() if name == 'egl' else 'OSMesa'}")
    assert render.select_backend({"MUJOCO_GL": "EGL"}, probe=lambda name: None) == "egl"
    # A forced backend that does not exist.
    with pytest.raises(RuntimeError, match="MUJOCO_GL='nosuchgl'.*unknown backend"):
        render.select_backend({"MUJOCO_GL": "nosuchgl"})


def test_no_backend_is_a_clear_error_or_osmesa_works(backend: str | None) -> None:
    """With a backend that does not work here forced, the error names it (OSMesa is tried for real)."""
    reason = render.probe_backend("osmesa")
    if reason is None:
        pytest.skip("OSMesa works on this machine")
    with pytest.raises(RuntimeError, match="MUJOCO_GL='osmesa' cannot make an OpenGL context"):
        render.select_backend({"MUJOCO_GL": "osmesa"})


def _goal_poses() -> tuple[np.ndarray, np.ndarray]:
    model = render.body_model("hopper")
    q0 = model.qpos0.copy()
    rollouts = np.repeat(q0[None, None], 2, 0).repeat(5, 1)  # (2 goals, 5 steps, nq)
    rollouts[:, :, 0] = np.linspace(0.0, 0.4, 5)  # sliding forward
    goals = rollouts[:, 3].copy()
    goals[0, 1] += 0.3  # goal 0: step 3's pose lifted by 0.3 m; goal 1: exactly step 3
    return rollouts, goals


def test_goal_frames_without_a_backend_is_a_clear_error(monkeypatch: pytest.MonkeyPatch,
                                                        tmp_path: os.PathLike) -> None:
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render.backend, "probe_backend", lambda name: f"lib{name} not found")
    render.gl_backend.cache_clear()
    try:
        with pytest.raises(RuntimeError, match="no OpenGL backend works here .egl: libegl not found; osmesa: "
                                               "libosmesa not found.*apt-get install"):
            render.goal_frames("hopper", *_goal_poses(), str(tmp_path / "frames.png"))
    finally:
        render.gl_backend.cache_clear()  # the real backend again for the other tests
    assert not os.path.exists(tmp_path / "frames.png")


def test_goal_frames_png_with_red_ghost(backend: str | None, tmp_path: os.PathLike) -> None:
    if backend is None:
        pytest.skip("no OpenGL backend here (the error is tested above)")
    from PIL import Image

    rollouts, goals = _goal_poses()
    config = render.RenderConfig(width=96, height=72)
    out = render.goal_frames("hopper", rollouts, goals, str(tmp_path / "frames.png"), config, columns=2)
    np.testing.assert_array_equal(out["step"], [3, 3])
    np.testing.assert_allclose(out["distance"], [0.09, 0.0], atol=1e-9)
    with Image.open(tmp_path / "frames.png") as image:
        assert image.size == (2 * 96, 72)

    # Where the goal differs from the frame, the ghost paints red pixels.
    with render.Offscreen(render.body_model("hopper"), config, "hopper") as renderer:
        camera = dict(lookat=np.array([0.3, 0.0, 1.2]), distance=3.0)  # the same view for both
        plain = renderer.render(rollouts[0, 3], **camera).astype(int)
        ghosted = renderer.render(rollouts[0, 3], goals[0], **camera).astype(int)
    changed = np.abs(ghosted - plain).sum(-1) > 30
    assert changed.sum() > 20
    red = ghosted[changed]
    assert (red[:, 0] - red[:, 1:].max(1)).mean() > 30


@pytest.mark.filterwarnings("ignore:no mp4 writer")
def test_videos_and_their_fallback(backend: str | None, hopper: envs.Env, tmp_path: os.PathLike) -> None:
    from PIL import Image

    frames = np.zeros((3, 8, 10, 3), np.uint8)
    frames[1, :, :, 0] = 255
    gif = render.write_video(str(tmp_path / "a.gif"), frames, fps=10)
    with Image.open(gif) as image:
        assert image.n_frames == 3
    if render.video._mp4_writer() is None:
        with pytest.warns(UserWarning, match="no mp4 writer"):
            written = render.write_video(str(tmp_path / "b.mp4"), frames, fps=10)
        assert written.endswith("b.gif") and os.path.exists(written)
    else:
        assert os.path.getsize(render.write_video(str(tmp_path / "b.mp4"), frames, fps=10)) > 0
    if backend is None:
        pytest.skip("no OpenGL backend here")
    model = render.body_model("hopper")
    goals = {"obs": np.stack([np.asarray(pursuit.starts(hopper, [0]).obs[0])] * 2),
             "qpos": np.stack([model.qpos0] * 2)}
    path = render.policy_video(hopper, lambda o, g: torch.zeros(o.shape[0], 3), goals, str(tmp_path / "p.mp4"),
                               steps_per_goal=3, config=render.RenderConfig(width=64, height=48))
    assert os.path.exists(path)
    if path.endswith(".gif"):
        with Image.open(path) as image:
            assert image.n_frames == 7 and image.size == (64, 48)


# --------------------------------------------------------------------------------------------------------
# `c3po render`
# --------------------------------------------------------------------------------------------------------


def _write_pose_goals(path: os.PathLike, env: envs.Env, n: int = 6) -> None:
    """Goals that are states of the env (observations with their qpos) after a few random steps."""
    from chronogem.dataset import save_goals

    state = env.reset(jax.random.key(0), n)
    for t in range(3):
        state = env.step(state, envs.uniform_actions(env, jax.random.key(t + 1), n))
    save_goals(str(path), env=env.name, obs=np.asarray(state.obs),
               physics={k: np.asarray(v) for k, v in state.physics.items()}, method="test", config={}, seed=0,
               interactions=3 * n)


@pytest.mark.filterwarnings("ignore:no mp4 writer")
def test_cli_render_draws_the_closest_frame_to_held_out_goals(hopper: envs.Env, backend: str | None,
                                                              tmp_path: os.PathLike,
                                                              capsys: pytest.CaptureFixture) -> None:
    from PIL import Image

    from c3po.cli import main

    write_policy(tmp_path / "policy", hopper)
    _write_pose_goals(tmp_path / "goals.npz", hopper)
    # bad input first: the maze, and a policy for another body
    assert main(f"render --env maze --policy {tmp_path / 'policy'} --goals x --out y".split()) == 2
    assert "render needs a body" in capsys.readouterr().err
    assert main(f"render --env walker2d --policy {tmp_path / 'policy'} --goals x --out y".split()) == 2
    assert "is a policy for 'hopper'" in capsys.readouterr().err
    if backend is None:
        pytest.skip("no OpenGL backend here")
    out = tmp_path / "out"
    # No config.json beside the policy: the paper's split of 4096 / 128 does not fit 6 goals, so give one.
    (tmp_path / "policy" / "config.json").write_text(json.dumps(
        {"config": {"num_train_goals": 4, "num_eval_goals": 2, "seed": 0, "episode_length": 5}}))
    assert main(f"render --env hopper --policy {tmp_path / 'policy'} --goals {tmp_path / 'goals.npz'} "
                f"--out {out} --num-goals 3".split()) == 0
    printed = capsys.readouterr().out
    assert "2 held-out goals" in printed  # only the evaluation split is shown
    with Image.open(out / "goal_frames.png") as image:
        assert image.size[0] > image.size[1] > 0
    assert any(name.startswith("reaching.") for name in os.listdir(out))
