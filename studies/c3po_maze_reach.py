"""Where a C3PO policy reaches in the maze: for each held-out goal of its run, one episode from the start,
the point of closest approach; success per room at fixed thresholds, and a picture of the goals, the
points reached and the rooms.

    python studies/c3po_maze_reach.py --run runs/c3po_cpu/maze_chronogem \\
        --goals runs/c3po_cpu/maze_explore/goals.npz --out benchmarks/results/c3po_cpu/maze_chronogem

Writes OUT/reach.png, OUT/paths.png (seed 0's paths toward a few goals of each room), OUT/reach.json and
OUT/reach.md. The goals are the run's own held-out split (its seed
and sizes), the episode its training length, the actions deterministic (``--sample-actions``: drawn from
the policy, as in training; torch seeded 0), 3 env seeds (the maze's start noise).
"""

from __future__ import annotations

import argparse
import os

import numpy as np


EPS = (1.0, 10.0, 100.0)  # squared maze units: within 1, 3.2 and 10 units of the goal, beside the run's own


def run_config(run: str):
    """The C3POConfig of a run folder: its checkpoint's, or its ``config.json``'s where it has no checkpoint
    (a committed run keeps only its small files)."""
    import json

    from c3po.train import config_from_dict, read_checkpoint_config

    if os.path.isfile(os.path.join(run, "checkpoint.pt")):
        return read_checkpoint_config(run)
    with open(os.path.join(run, "config.json")) as f:
        return config_from_dict(json.load(f)["config"])


def closest_points(run: str, goals_path: str, seeds: tuple[int, ...],
                   sample: bool = False, episode_length: int | None = None) -> dict[str, np.ndarray]:
    """(seeds, G, 2) closest points reached, (seeds, G) their squared distances, (G, 2) the goals; the
    progress along the walls (seeds, G): 1 - the shortest path length left at the best point / the start's
    (0: never nearer than the start, 1: at the goal); seed 0's paths (T + 1, G, 2). ``episode_length``: T
    (default: the run's training length)."""
    import jax
    import torch

    from c3po import load_policy, make_evaluator
    from c3po.evaluate import flat_policy
    from c3po.geodesic import Geodesic
    from c3po.goals import body_points, goal_distance
    from c3po.train import goal_split
    from chronogem import envs

    config = run_config(run)
    _, eval_goals, overrides = goal_split("maze", goals_path, config)
    env = envs.make("maze", **overrides)
    policy = load_policy(run)
    policy.net.deterministic = not sample
    torch.manual_seed(0)
    steps = config.episode_length if episode_length is None else episode_length
    evaluator = make_evaluator(env, eval_goals.obs, steps, jax.random.key(0))
    act = flat_policy(policy, evaluator.task)
    task = evaluator.task
    path = Geodesic(env.walls)
    goals = eval_goals.obs.float()
    origin = torch.as_tensor(env.config.start, dtype=torch.float32).expand_as(goals)
    start = path(origin, goals)
    points, distances, progress, paths = [], [], [], []
    for seed in seeds:
        evaluator.reset(jax.random.key(seed))
        best = torch.full((evaluator.num_envs,), float("inf"))
        shortest = start.clone()
        where = torch.zeros(evaluator.num_envs, 2)
        trace = [origin]
        for _ in range(evaluator.episode_length):
            batch = evaluator.collect(act)
            obs, goal = task.split_obs(batch["next_obs"])
            d = goal_distance(body_points(task.layout, obs), body_points(task.layout, goal))
            closer = batch["keep"] & (d < best)
            best = torch.where(closer, d, best)
            where = torch.where(closer[:, None], obs, where)
            shortest = torch.where(batch["keep"], torch.minimum(shortest, path(obs, goal)), shortest)
            trace.append(torch.where(batch["keep"][:, None], obs, trace[-1]))
        points.append(where.numpy())
        distances.append(best.numpy())
        progress.append((1.0 - shortest / start.clamp(min=1e-6)).numpy())
        paths.append(torch.stack(trace).numpy())
    return {"points": np.stack(points), "distance": np.stack(distances), "goals": goals.numpy(),
            "progress": np.stack(progress), "paths": paths[0],
            "env": env, "steps": steps, "eps": tuple(sorted({*EPS, *config.eval_eps}))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a `c3po train` folder on the maze")
    p.add_argument("--goals", required=True, help="its goal file")
    p.add_argument("--out", required=True)
    p.add_argument("--sample-actions", action="store_true", help="actions drawn from the policy, not its mean")
    p.add_argument("--episode-length", type=int, default=None, help="steps an episode (default: the run's training "
                   "length)")
    args = p.parse_args()
    if args.episode_length is not None and args.episode_length < 1:
        raise SystemExit(f"--episode-length must be >= 1, got {args.episode_length}")
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table, provenance

    seeds = (0, 1, 2)
    r = closest_points(args.run, args.goals, seeds, sample=args.sample_actions, episode_length=args.episode_length)
    actions = "sampled actions" if args.sample_actions else "deterministic actions"
    env, goals, dist, thresholds = r["env"], r["goals"], r["distance"], r["eps"]
    names = [n for n, _ in env.config.rooms] + ["corridor"]
    room = np.asarray(env.room_index(goals))  # (G,), -1: no room
    rows, per_room = [], {}
    for i, name in enumerate(names):
        mask = room == (i if i < len(names) - 1 else -1)
        if not mask.any():
            continue
        at = {f"success@{e:g}": float((dist[:, mask] < e).mean()) for e in thresholds}
        per_room[name] = {"goals": int(mask.sum()), **at, "progress": float(r["progress"][:, mask].mean())}
        rows.append([name, int(mask.sum())] + [at[f"success@{e:g}"] for e in thresholds] + [per_room[name]["progress"]])
    overall = {f"success@{e:g}": float((dist < e).mean()) for e in thresholds}
    overall["progress"] = float(r["progress"].mean())
    rows.append(["all", len(goals)] + [overall[f"success@{e:g}"] for e in thresholds] + [overall["progress"]])
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "reach.json"), {"device": device_name(), "run": args.run, "seeds": list(seeds),
                                                      "episode_length": r["steps"], "per_room": per_room,
                                                      "all": overall, "eps": list(thresholds),
                                                      "actions": actions,
                                                      **provenance({"policy": args.run, "goals": args.goals})},
               sort_keys=True)
    header = ["room of the goal", "goals"] + [f"reached within eps {e:g}" for e in thresholds] + ["progress"]
    write_atomic(os.path.join(args.out, "reach.md"),
                 f"# C3PO on the maze: held-out goals reached, by room\n\n{device_name()}; run `{args.run}`; one "
                 f"episode of {r['steps']} steps per goal and env seed ({len(seeds)} seeds), {actions}; "
                 f"success: the closest squared distance below eps (maze units^2); progress: 1 - the shortest path "
                 f"around the walls left at the episode's best point / the start's (0: never nearer than the start "
                 f"along the walls, 1: at the goal), mean over goals and seeds.\n\n" + markdown_table(header, rows))

    _plot(os.path.join(args.out, "reach.png"), r, per_room, overall)
    _plot_paths(os.path.join(args.out, "paths.png"), r)
    print(open(os.path.join(args.out, "reach.md")).read())


def _walls(ax, env) -> None:
    from matplotlib.patches import Rectangle

    for x0, y0, x1, y1 in env.walls:
        x0, y0, x1, y1 = max(-100, x0), max(-100, y0), min(100, x1), min(100, y1)
        if x1 > x0 and y1 > y0:
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.3"))


def _plot_paths(path: str, r: dict, per_room: int = 6) -> None:
    """Seed 0's paths toward the first ``per_room`` held-out goals of each room, a colour per goal."""
    from chronogem.files import save_png
    from chronogem.plots import pyplot

    env, goals, paths = r["env"], r["goals"], r["paths"]
    room = np.asarray(env.room_index(goals))
    plt = pyplot()
    fig, axes = plt.subplots(1, len(env.config.rooms), figsize=(5 * len(env.config.rooms), 5))
    for i, (ax, (name, _)) in enumerate(zip(np.atleast_1d(axes), env.config.rooms)):
        _walls(ax, env)
        for k, g in enumerate(np.flatnonzero(room == i)[:per_room]):
            ax.plot(paths[:, g, 0], paths[:, g, 1], color=f"C{k}", lw=0.8)
            ax.plot(*goals[g], marker="o", color=f"C{k}", ms=6)
        ax.plot(*env.config.start, marker="*", ms=12, color="gold", ls="")
        ax.set_xlim(-100, 100), ax.set_ylim(-100, 100), ax.set_aspect("equal")
        ax.set_title(f"goals in the {name} room: paths (seed 0), goals as dots", fontsize=9)
    fig.tight_layout()
    save_png(path, fig)


def _plot(path: str, r: dict, per_room: dict, overall: dict) -> None:
    """The maze with its walls and rooms, each goal joined to the closest point reached (seed 0)."""
    from matplotlib.patches import Rectangle

    from chronogem.files import save_png
    from chronogem.plots import pyplot

    env, goals, dist = r["env"], r["goals"], r["distance"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5.4))
    _walls(ax, env)
    for name, (x0, y0, x1, y1) in env.config.rooms:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls=":", color="0.5"))
        s = per_room.get(name, {}).get("success@10")
        ax.text((x0 + x1) / 2, y1 - 4, f"{name}" + (f": {s:.0%} within 3.2" if s is not None else ""),
                ha="center", fontsize=7)
    reached = dist[0] < 10.0
    pts = r["points"][0]
    for g, q, ok in zip(goals, pts, reached):
        ax.plot([g[0], q[0]], [g[1], q[1]], color="C2" if ok else "C3", lw=0.6, alpha=0.6)
    ax.scatter(goals[:, 0], goals[:, 1], s=10, c=np.where(reached, "C2", "C3"), label="goals (green: reached within "
               "3.2, seed 0)", zorder=3)
    ax.scatter(pts[:, 0], pts[:, 1], s=6, marker="x", c="k", label="closest point reached", zorder=4)
    ax.plot(*env.config.start, marker="*", ms=12, color="gold", ls="", label="start", zorder=5)
    ax.set_xlim(-100, 100), ax.set_ylim(-100, 100), ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(f"C3PO on the maze: {overall['success@10']:.0%} of {len(goals)} held-out goals within 3.2 units",
                 fontsize=9)
    fig.tight_layout()
    save_png(path, fig)


if __name__ == "__main__":
    main()
