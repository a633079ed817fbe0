"""Where a maze C3PO run's training episodes went: the transitions in its checkpoint's replay (the last
``buffer_size`` of the run), grouped by the room of the goal they pursued, with the share of their points in
each room and corridor, the share within 5 units of the goal, and the share that terminated (reached the
curriculum's eps of its time). The evaluation's policy is deterministic; these are the training policy's
samples, so the two can differ.

    python studies/c3po_maze_replay.py --run runs/c3po_maze_path_g09 \\
        --out benchmarks/results/c3po_maze_features_collision_cpu_2026-12-25/replay_path_gamma09_9.7M

Writes OUT.md and OUT.json. Needs the run's ``checkpoint.pt`` with its replay (``--checkpoint-replay``, the
CPU's default).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

NEAR = 25.0  # squared maze units: within 5 units, the maze's finest evaluation tolerance


def replay_points(run: str) -> dict[str, np.ndarray]:
    """The replay's points (n, 2), goals (n, 2) and terminations (n,), and the curriculum's eps at the end."""
    import torch

    from c3po.checkpoint import CHECKPOINT_FORMAT
    from chronogem.files import load_torch

    saved = load_torch(os.path.join(run, "checkpoint.pt"), CHECKPOINT_FORMAT, "C3PO checkpoint")
    if saved.get("env") != "maze":
        raise ValueError(f"{run}: a run on {saved.get('env')!r}, not the maze")
    buffers = saved["buffer"]
    if not buffers or "next_obs" not in buffers[0]:
        raise ValueError(f"{run}: its checkpoint holds no replay (trained with --no-checkpoint-replay)")
    obs = torch.cat([b["next_obs"] for b in buffers]).numpy()
    done = torch.cat([b["terminated"] for b in buffers]).numpy()
    return {"points": obs[:, :2], "goals": obs[:, -2:], "terminated": done,
            "eps": float(saved["curriculum"]["eps"])}


def by_goal_room(env, replay: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """For each room of the goals: its share of the transitions, the rooms' and corridors' shares of its
    points, the share within 5 units of its goal and the share that terminated."""
    goal_room = np.asarray(env.room_index(replay["goals"]))
    names = [name for name, _ in env.config.rooms]
    out = {}
    for i, name in enumerate(names):
        mine = goal_room == i
        if not mine.any():
            continue
        points, goals = replay["points"][mine], replay["goals"][mine]
        shares = env.room_shares(points, corridor=True)
        near = ((points - goals) ** 2).sum(1) < NEAR
        out[name] = {"share": float(mine.mean()), **{f"in {k}": v for k, v in shares.items()},
                     "within 5 units": float(near.mean()), "terminated": float(replay["terminated"][mine].mean())}
    return out


def main() -> None:
    from chronogem import envs
    from chronogem.files import file_record, write_json, write_text
    from chronogem.report import markdown_table

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a `c3po train` folder on the maze, with its checkpoint")
    p.add_argument("--out", required=True, help="output stem: OUT.md and OUT.json")
    args = p.parse_args()
    replay = replay_points(args.run)
    rows = by_goal_room(envs.make("maze"), replay)
    record = {"run": file_record(os.path.join(args.run, "checkpoint.pt")), "transitions": len(replay["points"]),
              "eps_at_the_end": replay["eps"], "by_goal_room": rows}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    write_json(args.out + ".json", record)
    columns = list(next(iter(rows.values())))
    table = markdown_table(["room of the goal", *columns],
                           [[name, *(f"{r[c]:.3g}" for c in columns)] for name, r in rows.items()])
    write_text(args.out + ".md", f"# Where the training episodes of `{args.run}` went\n\n"
               f"The last {len(replay['points'])} transitions (its replay), by the room of the goal pursued; the "
               f"shares of their points by room (corridors: in no room); eps at the end {replay['eps']:.3g}.\n\n"
               + table)
    print(table)


if __name__ == "__main__":
    main()
