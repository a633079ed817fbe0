"""Where a C3PO policy reaches in the maze: for each held-out goal of its run, one episode from the start,
the point of closest approach; success per room at fixed thresholds, and a picture of the goals, the
points reached and the rooms.

    python studies/c3po_maze_reach.py --run runs/c3po_cpu/maze_chronogem \\
        --goals runs/c3po_cpu/maze_explore/goals.npz --out benchmarks/results/c3po_cpu/maze_chronogem

Writes OUT/reach.png, OUT/reach.json and OUT/reach.md. The goals are the run's own held-out split (its seed
and sizes), the episode its training length, the actions deterministic, 3 env seeds (the maze's start
noise).
"""

from __future__ import annotations

import argparse
import os

import numpy as np


EPS = (1.0, 10.0, 100.0)  # squared maze units: within 1, 3.2 and 10 units of the goal, beside the run's own


def closest_points(run: str, goals_path: str, seeds: tuple[int, ...]) -> dict[str, np.ndarray]:
    """(seeds, G, 2) closest points reached, (seeds, G) their squared distances, (G, 2) the goals."""
    import jax
    import torch

    from c3po import load_policy, make_evaluator
    from c3po.evaluate import flat_policy
    from c3po.goals import body_points, goal_distance
    from c3po.train import goal_split, read_checkpoint_config
    from chronogem import envs

    config = read_checkpoint_config(run)
    _, eval_goals, overrides = goal_split("maze", goals_path, config)
    env = envs.make("maze", **overrides)
    policy = load_policy(run)
    evaluator = make_evaluator(env, eval_goals.obs, config.episode_length, jax.random.key(0))
    act = flat_policy(policy, evaluator.task)
    task = evaluator.task
    points, distances = [], []
    for seed in seeds:
        evaluator.reset(jax.random.key(seed))
        best = torch.full((evaluator.num_envs,), float("inf"))
        where = torch.zeros(evaluator.num_envs, 2)
        for _ in range(evaluator.episode_length):
            batch = evaluator.collect(act)
            obs, goal = task.split_obs(batch["next_obs"])
            d = goal_distance(body_points(task.layout, obs), body_points(task.layout, goal))
            closer = batch["keep"] & (d < best)
            best = torch.where(closer, d, best)
            where = torch.where(closer[:, None], obs, where)
        points.append(where.numpy())
        distances.append(best.numpy())
    return {"points": np.stack(points), "distance": np.stack(distances), "goals": eval_goals.obs.numpy(),
            "env": env, "steps": config.episode_length, "eps": tuple(sorted({*EPS, *config.eval_eps}))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a `c3po train` folder on the maze")
    p.add_argument("--goals", required=True, help="its goal file")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table, provenance

    seeds = (0, 1, 2)
    r = closest_points(args.run, args.goals, seeds)
    env, goals, dist, thresholds = r["env"], r["goals"], r["distance"], r["eps"]
    names = [n for n, _ in env.config.rooms] + ["corridor"]
    room = np.asarray(env.room_index(goals))  # (G,), -1: no room
    rows, per_room = [], {}
    for i, name in enumerate(names):
        mask = room == (i if i < len(names) - 1 else -1)
        if not mask.any():
            continue
        at = {f"success@{e:g}": float((dist[:, mask] < e).mean()) for e in thresholds}
        per_room[name] = {"goals": int(mask.sum()), **at}
        rows.append([name, int(mask.sum())] + [at[f"success@{e:g}"] for e in thresholds])
    overall = {f"success@{e:g}": float((dist < e).mean()) for e in thresholds}
    rows.append(["all", len(goals)] + [overall[f"success@{e:g}"] for e in thresholds])
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, "reach.json"), {"device": device_name(), "run": args.run, "seeds": list(seeds),
                                                      "episode_length": r["steps"], "per_room": per_room,
                                                      "all": overall, "eps": list(thresholds),
                                                      **provenance({"policy": args.run, "goals": args.goals})},
               sort_keys=True)
    header = ["room of the goal", "goals"] + [f"reached within eps {e:g}" for e in thresholds]
    write_atomic(os.path.join(args.out, "reach.md"),
                 f"# C3PO on the maze: held-out goals reached, by room\n\n{device_name()}; run `{args.run}`; one "
                 f"episode of {r['steps']} steps per goal and env seed ({len(seeds)} seeds), deterministic actions; "
                 f"success: the closest squared distance below eps (maze units^2).\n\n" + markdown_table(header, rows))

    _plot(os.path.join(args.out, "reach.png"), r, per_room, overall)
    print(open(os.path.join(args.out, "reach.md")).read())


def _plot(path: str, r: dict, per_room: dict, overall: dict) -> None:
    """The maze with its walls and rooms, each goal joined to the closest point reached (seed 0)."""
    from matplotlib.patches import Rectangle

    from chronogem.files import save_png
    from chronogem.plots import pyplot

    env, goals, dist = r["env"], r["goals"], r["distance"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5.4))
    for x0, y0, x1, y1 in env.walls:
        x0, y0, x1, y1 = max(-100, x0), max(-100, y0), min(100, x1), min(100, y1)
        if x1 > x0 and y1 > y0:
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.3"))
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
