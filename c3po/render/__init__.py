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

from c3po.render.backend import (BACKENDS, GHOST_RGBA, Offscreen, RenderConfig, body_model, closest_frames,
                                 control_dt, gl_backend, pose_points, probe_backend, select_backend)
from c3po.render.figures import goal_frames, policy_goal_frames, policy_video, render_video
from c3po.render.video import tile, write_video

__all__ = ["BACKENDS", "GHOST_RGBA", "Offscreen", "RenderConfig", "body_model", "closest_frames", "control_dt",
           "gl_backend", "goal_frames", "policy_goal_frames", "policy_video", "pose_points", "probe_backend",
           "render_video", "select_backend", "tile", "write_video"]
