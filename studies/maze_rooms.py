"""A maze C3PO run's held-out goals reached, room by room: which rooms the policy gets to, at each of the
run's evaluation tolerances.

    python studies/maze_rooms.py RUN --goals GOALS --out DIR [--seeds 0 1 2]

RUN is a `c3po train --env maze` folder and GOALS the goal file it trained on: its evaluation goals are the
run's own (``chronogem.dataset.split`` with the run's sizes and seed), each pursued for the run's episode
length from the reset, once per seed (``c3po.evaluate_policy``). A goal counts as reached at eps when the
squared distance fell below eps during the episode. Writes DIR/rooms.json, rooms.md and rooms.png (the maze
with each goal coloured by the share of seeds that reached it at the tightest tolerance, beside the success
per room and tolerance).
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from c3po import evaluate_policy
from chronogem import envs
from chronogem.dataset import load_goals, split
from chronogem.files import save_png, write_json, write_text
from chronogem.report import markdown_table, provenance


def room_success(env: envs.Env, goals_xy: np.ndarray, min_distance: np.ndarray, eps: np.ndarray) -> dict:
    """{room: {eps: share of (seed, goal) pairs reached}, "goals": count} for each of the env's rooms and
    the corridors ("none"); ``min_distance`` (seeds, G), ``goals_xy`` (G, 2)."""
    rooms = np.asarray(env.room_index(goals_xy))
    names = [n for n, _ in env.config.rooms] + ["none"]
    out = {}
    for i, name in enumerate(names):
        at = rooms == (i if name != "none" else -1)
        if not at.any():
            continue
        out[name] = {"goals": int(at.sum()),
                     **{f"{e:g}": float((min_distance[:, at] < e).mean()) for e in eps}}
    return out


def draw(env: envs.Env, goals_xy: np.ndarray, reached: np.ndarray, table: dict, eps: np.ndarray, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8))
    for x0, y0, x1, y1 in env.walls:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.25"))
    sc = ax.scatter(goals_xy[:, 0], goals_xy[:, 1], c=reached, cmap="RdYlGn", vmin=0, vmax=1, s=18,
                    edgecolors="k", linewidths=0.3)
    ax.plot(*env.config.start, marker="*", color="blue", markersize=12, label="start")
    ax.set(xlim=(-100, 100), ylim=(-100, 100), aspect="equal", title=f"held-out goals reached at eps {eps[0]:g}")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(sc, ax=ax, label="share of seeds")
    rooms = list(table)
    width = 0.8 / len(eps)
    for j, e in enumerate(eps):
        bx.bar(np.arange(len(rooms)) + j * width, [table[r][f"{e:g}"] for r in rooms], width,
               label=f"eps {e:g} ({np.sqrt(e):g} units)")
    bx.set_xticks(np.arange(len(rooms)) + width * (len(eps) - 1) / 2,
                  [f"{r}\n({table[r]['goals']} goals)" for r in rooms])
    bx.set(ylim=(0, 1.05), ylabel="held-out goals reached", title="by room")
    bx.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a `c3po train --env maze` folder")
    p.add_argument("--goals", required=True, help="the goal file the run trained on")
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = p.parse_args()
    with open(os.path.join(args.run, "config.json")) as f:
        saved = json.load(f)
    if saved.get("env") != "maze":
        raise SystemExit(f"error: {args.run} is a run on {saved.get('env')!r}, not the maze")
    cfg = saved["config"]
    env = envs.make("maze", **dict(saved.get("env_overrides") or {}))
    goals = load_goals(args.goals, env="maze")
    _, held_out = split(goals, cfg["num_train_goals"], cfg["num_eval_goals"], cfg["sac"]["seed"])
    eps = np.asarray(sorted(cfg["eval_eps"]), np.float64)  # increasing, as the AUC needs
    result = evaluate_policy(args.run, env, held_out, cfg["episode_length"], args.seeds, eps)
    xy = held_out.obs[:, :2].numpy()
    table = room_success(env, xy, result["min_distance"], eps)
    os.makedirs(args.out, exist_ok=True)
    steps = cfg.get("total_env_steps")
    record = {"rooms": table, "eps": eps.tolist(), "seeds": args.seeds, "overall": dict(zip(
        [f"{e:g}" for e in eps], result["curve_mean"].tolist())), "total_env_steps": steps,
        **provenance({"policy": args.run, "goals": args.goals})}
    write_json(os.path.join(args.out, "rooms.json"), record)
    rows = [[r, v["goals"], *(f"{v[f'{e:g}']:.3f}" for e in eps)] for r, v in table.items()]
    rows.append(["all", len(xy), *(f"{c:.3f}" for c in result["curve_mean"])])
    write_text(os.path.join(args.out, "rooms.md"), f"# Held-out maze goals reached by room ({args.run})\n\n"
               + markdown_table(["room", "goals", *(f"eps {e:g}" for e in eps)], rows) + "\n")
    reached = (result["min_distance"] < eps[0]).mean(0)
    save_png(os.path.join(args.out, "rooms.png"), draw(env, xy, reached, table, eps, f"C3PO on the maze: {args.run}"))
    print(open(os.path.join(args.out, "rooms.md")).read())


if __name__ == "__main__":
    main()
