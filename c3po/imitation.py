"""Zero-shot imitation (the paper's section "Zero-shot imitation" and its appendix): a C3PO policy asked to
reach, in turn, every n-th state of a demonstration, scored by the environment's own return
(``c3po.expert.forward_reward``).

- ``expert_trajectory``: one deterministic demonstration of a forward-reward expert (``c3po.expert``).
- ``pursue`` / ``imitate``: the C3PO policy is given target after target. Switching rule: the policy moves on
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
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import torch
from torch import Tensor

from c3po.expert import REWARDED, ForwardReward, ForwardTask, forward_reward
from c3po.goals import body_points, goal_distance, goal_layout
from c3po.policy import call_policy
from chronogem import bridge, envs
from chronogem.agents.rollout import policy_rollout
from chronogem.envs import Env, State
from chronogem.explorer import Ancestry
from chronogem.files import atomic_write, write_text

GoalConditioned = Callable[[Tensor, Tensor], Tensor]  # (obs (num, d), goal (num, d)) -> (num, action_dim)
VideoFn = Callable[..., str]  # c3po.render.render_video's signature

# --------------------------------------------------------------------------------------------------------
# Trajectories and rollouts
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Trajectory:
    """One demonstration: states 0..T and the T actions between them."""

    obs: np.ndarray  # (T + 1, obs_dim) env observations (the body positions: C3PO's goal space)
    qpos: np.ndarray  # (T + 1, nq); the maze: its point (T + 1, 2)
    qvel: np.ndarray  # (T + 1, nv); the maze: empty (T + 1, 0)
    actions: np.ndarray  # (T, action_dim)
    rewards: np.ndarray  # (T,) the forward reward (zeros where the env has none)

    @property
    def ret(self) -> float:
        """The return: the sum of the rewards."""
        return float(np.sum(self.rewards))

    def __len__(self) -> int:
        return len(self.actions)


_step = jax.jit(lambda env, state, action: env.step(state, action), static_argnums=0)
# A batch of starts, start i = reset(keys[i], 1): the same state whether it is drawn alone or in a batch.
_starts = jax.jit(
    lambda env, keys: jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]),
                                             jax.vmap(lambda k: env.reset(k, 1))(keys)),
    static_argnums=0)


def starts(env: Env, seeds: Sequence[int]) -> State:
    """The initial states of env seeds ``seeds``: state i is ``env.reset(jax.random.key(seeds[i]), 1)``."""
    keys = jnp.stack([jax.random.key(int(s)) for s in seeds])
    return _starts(env, keys)


def _positions(state: State) -> tuple[Tensor, Tensor]:
    """(qpos, qvel) of a batch as torch tensors (the maze: its point and an empty velocity)."""
    p = state.physics
    if "qpos" in p:
        return bridge.to_torch(p["qpos"]), bridge.to_torch(p["qvel"])
    pos = bridge.to_torch(p["pos"])
    return pos, pos[:, :0]


def _reward_of(env: Env) -> ForwardReward | None:
    return forward_reward(env) if env.name in REWARDED else None


def _trajectory(env: Env, states: list[State], actions: list[Tensor]) -> Trajectory:
    """The Trajectory of row 0 of a recorded sequence of batched states (T + 1) and actions (T)."""
    obs = torch.stack([bridge.to_torch(s.obs)[0] for s in states]).cpu()
    pv = [_positions(s) for s in states]
    qpos = torch.stack([q[0] for q, _ in pv]).cpu()
    qvel = torch.stack([v[0] for _, v in pv]).cpu()
    acts = torch.stack([a.reshape(-1, a.shape[-1])[0] for a in actions]).cpu().to(torch.float32)
    reward = _reward_of(env)
    rewards = (reward(qpos[:-1], qpos[1:], qvel[1:], acts)["reward"] if reward is not None
               else torch.zeros(len(acts)))
    return Trajectory(obs.numpy(), qpos.numpy(), qvel.numpy(), acts.numpy(), rewards.numpy())


def expert_trajectory(expert: Callable[[Tensor], Tensor], env: Env, steps: int = 300, seed: int = 0) -> Trajectory:
    """The expert's deterministic demonstration of ``steps`` steps from the start of env seed ``seed``
    (the same start as ``starts(env, [seed])``). ``expert`` maps ForwardTask observations to actions."""
    task = ForwardTask(env, terminate_when_unhealthy=False)
    start = starts(env, [seed])
    velocity = torch.zeros(1, device=_positions(start)[0].device)  # forward velocity over the last step

    def act(state: State) -> Tensor:
        # ForwardTask.observe, in torch: its jitted step would compile the body once more per task object.
        qpos, qvel = _positions(state)
        return expert(torch.cat([qpos[:, task.skip:], qvel, velocity[:, None]], -1))

    states, actions = [start], []
    for state, action, nxt in policy_rollout(lambda s, a: _step(env, s, a), start, act, steps):
        velocity = (_positions(nxt)[0][:, 0] - _positions(state)[0][:, 0]) / task.reward_fn.dt  # act reads it
        states.append(nxt), actions.append(action)
    return _trajectory(env, states, actions)


def replay_actions(env: Env, start: State, actions: np.ndarray) -> Trajectory:
    """The trajectory of ``actions`` (T, action_dim) from the single state ``start`` (num = 1), with the
    env's forward reward if it has one."""
    given = iter(bridge.to_host(actions, torch.float32))
    states, acts = [start], []
    for _, action, nxt in policy_rollout(lambda s, a: _step(env, s, a), start, lambda _: next(given)[None],
                                         len(actions)):
        states.append(nxt), acts.append(action)
    return _trajectory(env, states, acts)


@dataclasses.dataclass
class Pursuit:
    """A batch of ``num`` rollouts of a goal-conditioned policy pursuing targets in turn (``pursue``)."""

    obs: np.ndarray  # (T + 1, num, obs_dim) observations, the initial one first
    qpos: np.ndarray  # (T + 1, num, nq)
    actions: np.ndarray  # (T, num, action_dim)
    rewards: np.ndarray | None  # (T, num) the env's forward reward, if it has one
    target: np.ndarray  # (T, num) int: the target pursued during each step
    distance: np.ndarray  # (T, num): C3PO's distance to that target after the step
    reached: np.ndarray  # (T, num) bool: within eps of it after the step
    num_targets: int

    @property
    def returns(self) -> np.ndarray:
        """(num,) the return of each rollout (NaN without a reward)."""
        if self.rewards is None:
            return np.full(self.obs.shape[1], np.nan)
        return self.rewards.sum(0)

    def target_min_distance(self) -> np.ndarray:
        """(num, num_targets) the smallest distance to each target while it was pursued (inf: never)."""
        out = np.full((self.obs.shape[1], self.num_targets), np.inf)
        for t in range(self.target.shape[0]):
            rows = np.arange(self.target.shape[1])
            k = self.target[t]
            out[rows, k] = np.minimum(out[rows, k], self.distance[t])
        return out


def pursue(policy: GoalConditioned, env: Env, targets: Any, steps: int, budget: int, eps: float | None = None,
           start: State | None = None, seeds: Sequence[int] = (0,)) -> Pursuit:
    """Roll ``policy`` out for ``steps`` steps from ``start`` (a batch of states; default the starts of env
    ``seeds``), every rollout pursuing ``targets`` (K, obs_dim) in turn: it moves to the next target once
    within ``eps`` of the current one (if ``eps`` is given) or after ``budget`` steps on it, and stays on
    the last one. Actions come from ``policy(obs, goal)`` with torch tensors (num, obs_dim)."""
    if budget < 1 or steps < 1:
        raise ValueError(f"pursue: budget and steps must be >= 1, got {budget}, {steps}")
    layout = goal_layout(env)
    state = starts(env, seeds) if start is None else start
    obs = bridge.to_torch(state.obs)
    goals = bridge.to_host(targets, torch.float32).to(obs.device)
    if goals.ndim != 2 or goals.shape[1] != env.obs_dim or len(goals) == 0:
        raise ValueError(f"pursue: targets must be (K, {env.obs_dim}), got {tuple(goals.shape)}")
    reward = _reward_of(env)
    num, last = obs.shape[0], len(goals) - 1
    k = torch.zeros(num, dtype=torch.int64, device=obs.device)
    on_target = torch.zeros_like(k)
    threshold = torch.tensor(-math.inf if eps is None else float(eps), device=obs.device)
    q, v = _positions(state)
    rec: dict[str, list[Tensor]] = {n: [] for n in ("obs", "qpos", "action", "reward", "target", "distance", "reached")}
    rec["obs"].append(obs), rec["qpos"].append(q)

    def act(_: State) -> Tensor:  # reads obs, v and k as the loop body leaves them
        return call_policy(policy, obs, goals[k], v, check_finite=False).to(obs.device)

    for _, action, nxt in policy_rollout(lambda s, a: _step(env, s, a), state, act, steps):
        goal = goals[k]
        next_obs = bridge.to_torch(nxt.obs)
        nq, nv = _positions(nxt)
        distance = goal_distance(body_points(layout, next_obs), body_points(layout, goal))
        reached = distance < threshold
        if reward is not None:
            rec["reward"].append(reward(q, nq, nv, action)["reward"])
        for name, value in (("obs", next_obs), ("qpos", nq), ("action", action), ("target", k),
                            ("distance", distance), ("reached", reached)):
            rec[name].append(value)
        on_target = on_target + 1
        advance = reached | (on_target >= budget)
        k = torch.clamp(k + advance.to(k.dtype), max=last)
        on_target = torch.where(advance, torch.zeros_like(on_target), on_target)
        obs, q, v = next_obs, nq, nv
    out = {n: torch.stack(v).cpu().numpy() for n, v in rec.items() if v}
    return Pursuit(out["obs"], out["qpos"], out["action"], out.get("reward"), out["target"], out["distance"],
                   out["reached"], len(goals))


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
    lines = ["| Environment | Policy | Expert | Zero-shot imitation | Imitation / expert | Runs |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        per = r.get("per_policy") or []
        shown = per + ([{**r, "policy": "all pooled", "runs": len(r["runs"])}] if len(per) != 1 else [])
        for p in shown:
            lines.append(f"| {r['env']} | {p['policy']} | {r['expert_return']:.2f} | {p['imitation_mean']:.2f} ± "
                         f"{p['imitation_std']:.2f} | {p['ratio']:.2f} | {p['runs']} |")
    return "\n".join(lines) + "\n"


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
    with its recorded actions, as in ``chronogem.explorer.replay``. Returns the initial state (a batch of
    one), the trajectory, and the replay's error: C3PO's distance between its last state and the stored
    goal (zero up to floating-point differences between devices)."""
    anc = goals.ancestry
    if anc is None:
        raise ValueError("chronogem_demo: the dataset has no ancestry (load it with with_ancestry=True; it must "
                         "have been saved with it)")
    if not 0 <= index < len(goals):
        raise IndexError(f"chronogem_demo: index {index} outside the dataset's {len(goals)} states")
    initial = State(physics={k: jnp.asarray(np.asarray(v)) for k, v in anc["initial"].items()},
                    obs=jnp.asarray(np.asarray(anc["initial_obs"])))
    ancestry = Ancestry(initial, [np.asarray(p) for p in anc["parents"]], [np.asarray(a) for a in anc["actions"]])
    first = int(ancestry.lineage(index)[0])
    start = jax.tree_util.tree_map(lambda x: x[first:first + 1], initial)
    trajectory = replay_actions(env, start, ancestry.trajectory_actions(index))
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


def imitation_study(folder: str, env: Env, policies: Sequence[tuple[str, GoalConditioned]],
                    expert: Callable[[Tensor], Tensor], config: StudyConfig, extra: dict[str, Any],
                    goals: Any = None, video: VideoFn | None = None, shown_as: str | None = None) -> dict[str, Any]:
    """The expert's demonstration (``expert_trajectory.npz``) imitated by every policy on ``config.seeds``
    env seeds (``imitation.json`` and ``.md``, with ``extra`` beside the rows), the first policy's imitation
    of ChronoGEM trajectories when ``goals`` has their ancestry, and with ``video`` the demonstration and
    an imitation as videos, all written into ``folder``. Paths in the report name the folder as
    ``shown_as`` (where a staged folder will be moved). Returns the table's row."""
    demo = expert_trajectory(expert, env, config.steps, seed=0)
    save_trajectory(os.path.join(folder, "expert_trajectory.npz"), demo)
    seeds = tuple(range(config.seeds))
    row = imitation_table(env, policies, demo, config.every, seeds, config.eps, config.budget)
    extra = {**extra, "policy_env_steps": {label: getattr(p, "meta", {}).get("env_steps") for label, p in policies},
             "expert_seed": 0, "seeds": list(seeds)}
    first = policies[0][1]
    if goals is not None:
        extra["chronogem"] = _chronogem_rows(folder, env, first, goals, config, video)
    if video is not None:
        try:
            run = imitate(first, env, demo, config.every, config.eps, config.budget, seeds=seeds[:1])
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
