"""Why an imitation scores what it does: is the demonstration inside the goal sets' support, and how does
the imitator's path compare with the expert's?

- ``nearest_goal_distance``: for each demonstrated state, C3PO's distance (max over bodies of the squared
  distance) to the nearest goal of a set. A demonstration far from every training goal asks the policy
  for poses it never practised (the paper notes the imitation must stay within them).
- ``support_report``: per goal set, the median of those distances, the share of demonstrated states
  within ``eps`` of some goal, and the torso height of the set's goals beside the demonstration's.
- ``plot_diagnostics``: ``diagnostics.png``, four panels: the nearest-goal distance against the step per
  set, the torso-height distributions, and the imitator's root x and height against time beside the
  expert's.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from c3po.goals import body_points, goal_distance, goal_layout
from c3po.pursuit import Pursuit, Trajectory
from chronogem.envs import Env
from chronogem.files import save_png


def nearest_goal_distance(env: Env, states: Tensor, goals: Tensor, chunk: int = 4096) -> Tensor:
    """(T,) the smallest C3PO distance from each of ``states`` (T, obs_dim) to any of ``goals`` (N, obs_dim),
    computed ``chunk`` goals at a time."""
    layout = goal_layout(env)
    points = body_points(layout, states.to(torch.float32))[:, None]  # (T, 1, B, coord)
    best = torch.full((len(states),), float("inf"))
    for i in range(0, len(goals), chunk):
        g = body_points(layout, goals[i:i + chunk].to(torch.float32))[None]  # (1, n, B, coord)
        best = torch.minimum(best, goal_distance(points, g).amin(1))
    return best


def torso_heights(env: Env, obs: Tensor | np.ndarray) -> np.ndarray:
    """(n,) the torso's height in observations (n, obs_dim) (the torso body's last coordinate)."""
    layout = goal_layout(env)
    if layout.torso_z is None:
        raise ValueError(f"{env.name} has no torso height")
    return np.asarray(obs)[:, layout.torso_z]


def support_report(env: Env, demo: Trajectory, sets: Mapping[str, Tensor], eps: float = 0.25) -> dict[str, Any]:
    """Per goal set (name -> goals (N, obs_dim)): the median nearest-goal distance of the demonstration's
    states, the share within ``eps``, and the quartiles of the set's torso heights; with the
    demonstration's height range."""
    demo_obs = torch.as_tensor(demo.obs)
    heights = torso_heights(env, demo.obs)
    out: dict[str, Any] = {"eps": eps, "demo_height": [float(heights.min()), float(heights.max())], "sets": {}}
    for name, goals in sets.items():
        d = nearest_goal_distance(env, demo_obs, goals).numpy()
        h = torso_heights(env, goals.numpy())
        out["sets"][name] = {"median_nearest_distance": float(np.median(d)), "share_within_eps": float((d < eps).mean()),
                             "height_quartiles": [float(q) for q in np.quantile(h, [0.25, 0.5, 0.75])],
                             "height_max": float(h.max()),
                             "share_at_demo_height": float((h >= heights.min()).mean())}
    return out


def plot_diagnostics(path: str, env: Env, demo: Trajectory, sets: Mapping[str, Tensor],
                     imitation: Pursuit | None = None, eps: float = 0.25) -> str:
    """``diagnostics.png`` (see the module docstring); ``imitation``: the first rollout of a pursuit of the
    demonstration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(17, 3.8))
    demo_obs = torch.as_tensor(demo.obs)
    for name, goals in sets.items():
        ax[0].plot(nearest_goal_distance(env, demo_obs, goals).numpy(), label=name)
    ax[0].axhline(eps, color="k", ls=":", lw=1, label=f"eps {eps}")
    ax[0].set(yscale="log", xlabel="demonstration step", ylabel="distance to the nearest goal",
              title="is the demonstration in the goal set?")
    ax[0].legend(fontsize=8)
    for name, goals in sets.items():
        ax[1].hist(torso_heights(env, goals.numpy()), bins=50, density=True, histtype="step", label=name)
    ax[1].hist(torso_heights(env, demo.obs), bins=30, density=True, alpha=0.4, label="demonstration")
    ax[1].set(xlabel="torso height (m)", ylabel="density", title="torso heights")
    ax[1].legend(fontsize=8)
    z = torso_heights(env, demo.obs)
    ax[2].plot(demo.qpos[:, 0] - demo.qpos[0, 0], label="expert")
    ax[3].plot(z, label="expert")
    if imitation is not None:
        ax[2].plot(imitation.qpos[:, 0, 0] - imitation.qpos[0, 0, 0], label="imitator")
        ax[3].plot(torso_heights(env, imitation.obs[:, 0]), label="imitator")
    ax[2].set(xlabel="step", ylabel="root x advance (m)", title="forward progress")
    ax[3].set(xlabel="step", ylabel="torso height (m)", title="height")
    ax[2].legend(fontsize=8)
    fig.suptitle(f"{env.name}: zero-shot imitation diagnostics")
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)
    return path
