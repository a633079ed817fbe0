"""Zero-shot imitation (the paper's section "Zero-shot imitation" and its appendix): a C3PO policy asked to
reach, in turn, every n-th state of a demonstration, scored by the environment's own return
(``c3po.expert.forward_reward``).

- ``expert_trajectory`` (``c3po.pursuit``): one deterministic demonstration of a forward-reward expert.
- ``pursue`` (``c3po.pursuit``) / ``imitate``: the C3PO policy is given target after target. Switching rule: the policy moves on
  to the next target as soon as it is within ``eps`` of the current one (C3PO's success criterion on the
  max-over-bodies squared distance) or after ``budget`` steps on it, whichever comes first; by default
  ``budget = every_n``, so an imitator that never reaches a target keeps to the demonstration's clock, and
  ``eps = None`` (switch on the clock only). After the last target it keeps pursuing the last one. The
  imitation runs as many steps as the demonstration, and its return is the same forward reward summed over
  them (no termination: an unhealthy step just earns no healthy reward).
- ``imitation_table``: expert return against the mean and standard deviation over policies x env seeds of
  the imitation's return, as the paper's table (markdown and JSON).
- ``chronogem_demo`` / ``imitate_chronogem``: demonstrations rebuilt from a ChronoGEM dataset's ancestry (a
  final state's lineage replayed from its initial state with its recorded actions), imitated the same way.

- ``imitation_study``: all of it into one folder, as the command ``c3po imitate`` (``c3po.cli``) runs it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from typing import Any, Callable, Mapping, Sequence

import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor

from c3po.goals import body_points, goal_distance, goal_layout
from c3po.imitation_diagnostics import plot_diagnostics, support_report
from c3po.pursuit import GoalConditioned, Pursuit, Trajectory, expert_trajectory, pursue, replay_actions
from chronogem import bridge, envs, validate
from chronogem.envs import Env, State
from chronogem.explorer import Ancestry
from chronogem.files import atomic_write, write_text
from chronogem.report import markdown_table

VideoFn = Callable[..., str]  # c3po.render.render_video's signature

def target_steps(length: int, every_n: int) -> np.ndarray:
    """The demonstration's time steps used as targets: every_n, 2 every_n, ... up to ``length``."""
    if every_n < 1 or every_n > length:
        raise ValueError(f"every_n must be in [1, {length}], got {every_n}")
    return np.arange(every_n, length + 1, every_n)


@dataclasses.dataclass
class Imitation:
    """``imitate``'s result."""

    pursuit: Pursuit
    target_steps: np.ndarray  # (K,) the demonstration's time step of each target
    returns: np.ndarray  # (num,) the imitation's return per env seed
    seeds: tuple[int, ...]


def imitate(policy: GoalConditioned, env: Env, trajectory: Trajectory, every_n: int, eps: float | None = None,
            budget: int | None = None, seeds: Sequence[int] = (0,), steps: int | None = None) -> Imitation:
    """Zero-shot imitation: ``policy`` pursues every ``every_n``-th state of ``trajectory`` in turn (the
    switching rule of ``pursue``, ``budget`` default ``every_n``) for ``steps`` steps (default the
    trajectory's length), from the start of each env seed; returns the env's return of each."""
    at = target_steps(len(trajectory), every_n)
    run = pursue(policy, env, trajectory.obs[at], steps or len(trajectory), budget or every_n, eps, seeds=seeds)
    return Imitation(run, at, run.returns, tuple(int(s) for s in seeds))


def imitation_table(env: Env, policies: Sequence[tuple[str, GoalConditioned]], trajectory: Trajectory,
                    every_n: int, seeds: Sequence[int] = (0, 1, 2), eps: float | None = None,
                    budget: int | None = None) -> dict[str, Any]:
    """The paper's table row for one body: the demonstration's return, and the mean and standard deviation
    (over every policy x env seed, population std) of the imitation's return; ``runs`` lists each."""
    runs = []
    for label, policy in policies:
        result = imitate(policy, env, trajectory, every_n, eps, budget, seeds)
        for seed, ret in zip(result.seeds, result.returns):
            runs.append({"policy": label, "seed": seed, "return": float(ret)})
    def summary(rets: list[float]) -> dict[str, float]:
        a = np.asarray(rets)
        return {"imitation_mean": float(a.mean()), "imitation_std": float(a.std()),
                "ratio": float(a.mean() / trajectory.ret) if trajectory.ret else math.nan}

    per_policy = [{"policy": label, **summary([r["return"] for r in runs if r["policy"] == label]),
                   "runs": len([r for r in runs if r["policy"] == label])} for label, _ in policies]
    return {"env": env.name, "expert_return": trajectory.ret, **summary([r["return"] for r in runs]),
            "every_n": every_n, "steps": len(trajectory), "eps": eps, "budget": budget or every_n, "runs": runs,
            "per_policy": per_policy}


def table_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """Rows of ``imitation_table`` as the paper's markdown table: each policy on its own line (mean and
    standard deviation over its env seeds), then, with several policies, all of them pooled."""
    cells = []
    for r in rows:
        per = r.get("per_policy") or []
        shown = per + ([{**r, "policy": "all pooled", "runs": len(r["runs"])}] if len(per) != 1 else [])
        cells += [[r["env"], p["policy"], f"{r['expert_return']:.2f}",
                   f"{p['imitation_mean']:.2f} ± {p['imitation_std']:.2f}", f"{p['ratio']:.2f}", p["runs"]]
                  for p in shown]
    return markdown_table(["Environment", "Policy", "Expert", "Zero-shot imitation", "Imitation / expert", "Runs"],
                          cells)


def write_table(out: str, rows: Sequence[dict[str, Any]], extra: dict[str, Any] | None = None) -> None:
    """``imitation.json`` and ``imitation.md`` in the folder ``out``, atomically."""
    write_text(os.path.join(out, "imitation.json"), json.dumps({"rows": list(rows), **(extra or {})}, indent=2,
                                                                 default=str))
    write_text(os.path.join(out, "imitation.md"), table_markdown(rows))


# --------------------------------------------------------------------------------------------------------
# ChronoGEM demonstrations
# --------------------------------------------------------------------------------------------------------


def chronogem_demo(env: Env, goals: Any, index: int) -> tuple[State, Trajectory, float]:
    """The trajectory that led ChronoGEM to final state ``index`` of a dataset (a ``GoalSet`` loaded with
    ``with_ancestry=True``): its lineage's initial state (full physics, solver warm start included) replayed
    with its recorded actions (``Ancestry.trajectory``, as ``chronogem.explorer.replay``). Returns the
    initial state (a batch of one), the trajectory, and the replay's error: C3PO's distance between its last
    state and the stored goal (zero up to floating-point differences between devices)."""
    anc = goals.ancestry
    if anc is None:
        raise ValueError("chronogem_demo: the dataset has no ancestry (load it with with_ancestry=True; it must "
                         "have been saved with it)")
    if not 0 <= index < len(goals):
        raise IndexError(f"chronogem_demo: index {index} outside the dataset's {len(goals)} states")
    initial = State(physics={k: jnp.asarray(np.asarray(v)) for k, v in anc["initial"].items()},
                    obs=jnp.asarray(np.asarray(anc["initial_obs"])))
    ancestry = Ancestry(initial, [np.asarray(p) for p in anc["parents"]], [np.asarray(a) for a in anc["actions"]])
    start, actions = ancestry.trajectory(index)
    trajectory = replay_actions(env, start, actions)
    layout = goal_layout(env)
    last = torch.as_tensor(trajectory.obs[-1:])
    stored = bridge.to_host(goals.obs[index:index + 1], torch.float32)
    return start, trajectory, float(goal_distance(body_points(layout, last), body_points(layout, stored))[0])


def imitate_chronogem(policy: GoalConditioned, env: Env, goals: Any, indices: Sequence[int], every_n: int,
                      eps: float | None = None, budget: int | None = None, out: str | None = None,
                      video: VideoFn | None = None) -> list[dict[str, Any]]:
    """Imitation of ChronoGEM demonstrations: for each dataset index, its rebuilt trajectory imitated from
    the demonstration's own initial state. Per index: the replay error, the mean over targets of the
    smallest distance reached to each, the final distance to the demonstration's last state, and (with
    ``out`` and ``video``, e.g. ``c3po.render.render_video``, for a body) a video of the imitation with
    the demonstration at the same time as the red ghost."""
    layout = goal_layout(env)
    rows = []
    for i in indices:
        start, demo, replay_error = chronogem_demo(env, goals, int(i))
        at = target_steps(len(demo), every_n)
        run = pursue(policy, env, demo.obs[at], len(demo), budget or every_n, eps, start=start)
        final = goal_distance(body_points(layout, torch.as_tensor(run.obs[-1])),
                              body_points(layout, torch.as_tensor(demo.obs[-1:])))
        row = {"index": int(i), "replay_error": replay_error, "steps": len(demo), "every_n": every_n,
               "mean_target_distance": float(np.mean(run.target_min_distance())),
               "final_distance": float(final[0])}
        if out is not None and video is not None and envs.spec(env.name).body:
            row["video"] = video(env, run.qpos[:, 0], os.path.join(out, f"chronogem_{int(i)}.mp4"),
                                        ghost_qpos=demo.qpos)
        rows.append(row)
    return rows


def save_trajectory(path: str, trajectory: Trajectory) -> None:
    """A Trajectory as an .npz of its arrays, atomically."""
    atomic_write(path, lambda tmp: np.savez(tmp, **dataclasses.asdict(trajectory)), ".npz")


# --------------------------------------------------------------------------------------------------------
# The whole study (what `c3po imitate` runs)
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """The sizes of one imitation study (``c3po imitate``'s options)."""

    steps: int = 300
    """Length of the demonstration and of the imitation."""

    every: int = 10
    """Target every N-th demonstrated state."""

    seeds: int = 3
    """Env seeds per policy."""

    eps: float | None = None
    """Move to the next target once within this squared distance; None: on the clock only."""

    budget: int | None = None
    """Steps per target at most; None: ``every``."""

    trajectories: int = 4
    """ChronoGEM trajectories to imitate (with a goal set saved with its ancestry)."""

    goal_every: int = 4
    """Target every N-th state of those."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "steps", "seeds", "trajectories", "goal_every")
        validate.require(self, "every", lambda v: isinstance(v, int) and 1 <= v <= self.steps,
                         f"an integer in [1, steps = {self.steps}]")
        if self.budget is not None:
            validate.integer_at_least(self, 1, "budget")
        if self.eps is not None:
            validate.positive(self, "eps")


def imitation_study(folder: str, env: Env, policies: Sequence[tuple[str, GoalConditioned]],
                    expert: Callable[[Tensor], Tensor], config: StudyConfig, extra: dict[str, Any],
                    goals: Any = None, video: VideoFn | None = None, shown_as: str | None = None,
                    support: Mapping[str, Tensor] | None = None, expert_env: Env | None = None) -> dict[str, Any]:
    """The expert's demonstration (``expert_trajectory.npz``) imitated by every policy on ``config.seeds``
    env seeds (``imitation.json`` and ``.md``, with ``extra`` beside the rows), the first policy's imitation
    of ChronoGEM trajectories when ``goals`` has their ancestry, and with ``video`` the demonstration and
    an imitation as videos, and with ``support`` (name -> goals (N, obs_dim), the policies' training sets)
    the diagnostics of ``c3po.imitation_diagnostics`` (``diagnostics.png``, ``support`` in the JSON), all
    written into ``folder``. Paths in the report name the folder as ``shown_as`` (where a staged folder
    will be moved). The expert acts in ``expert_env`` where given (the same body at another strength: its
    demonstration's return is earned there), else in ``env``. Returns the table's row."""
    demo = expert_trajectory(expert, expert_env or env, config.steps, seed=0)
    save_trajectory(os.path.join(folder, "expert_trajectory.npz"), demo)
    seeds = tuple(range(config.seeds))
    row = imitation_table(env, policies, demo, config.every, seeds, config.eps, config.budget)
    extra = {**extra, "policy_env_steps": {label: getattr(p, "meta", {}).get("env_steps") for label, p in policies},
             "expert_seed": 0, "seeds": list(seeds)}
    first = policies[0][1]
    if goals is not None:
        extra["chronogem"] = _chronogem_rows(folder, env, first, goals, config, video)
    run = None
    if support:
        run = imitate(first, env, demo, config.every, config.eps, config.budget, seeds=seeds[:1])
        extra["support"] = support_report(env, demo, support)
        plot_diagnostics(os.path.join(folder, "diagnostics.png"), env, demo, support, run.pursuit)
    if video is not None:
        try:
            run = run or imitate(first, env, demo, config.every, config.eps, config.budget, seeds=seeds[:1])
            extra["videos"] = {"expert": video(env, demo.qpos, os.path.join(folder, "expert.mp4")),
                               "imitation": video(env, run.pursuit.qpos[:, 0], os.path.join(folder, "imitation.mp4"),
                                                  ghost_qpos=demo.qpos)}
        except RuntimeError as err:  # no OpenGL backend
            print(f"warning: no videos: {err}", file=sys.stderr)
    if shown_as is not None:
        for entry in [extra.get("videos") or {}] + list(extra.get("chronogem") or []):
            for key, path in list(entry.items()):
                if isinstance(path, str) and path.startswith(folder + os.sep):
                    entry[key] = os.path.join(shown_as, os.path.relpath(path, folder))
    write_table(folder, [row], extra)
    return row


def _chronogem_rows(folder: str, env: Env, policy: GoalConditioned, goals: Any, config: StudyConfig,
                    video: VideoFn | None) -> list[dict[str, Any]]:
    """``imitate_chronogem`` on ``config.trajectories`` final states spread over the dataset; without
    videos where no OpenGL backend can draw them."""
    spread = np.linspace(0, len(goals) - 1, max(1, config.trajectories)).round().astype(int)
    indices = np.unique(spread).tolist()
    try:
        return imitate_chronogem(policy, env, goals, indices, config.goal_every, config.eps, None, out=folder,
                                 video=video)
    except RuntimeError as err:
        if video is None:
            raise
        print(f"warning: {err}; ChronoGEM imitation without videos", file=sys.stderr)
        return imitate_chronogem(policy, env, goals, indices, config.goal_every, config.eps, None, out=folder)
