"""How many of ChronoGEM's maze states sit against a wall, against a uniform sample of the free space, at
the maze's CPU settings and at settings that weigh the inverse density less.

    python studies/maze_wall_share.py --out benchmarks/results/maze_wall_share_cpu

Each setting runs ChronoGEM on the default layout (N, K = 4, T steps; the maze's settings of
``chronogem.explorer.env_defaults`` with the variant's fields replaced) and measures the share of the final
states within ``--within`` units of a wall or of the square's edge. A move blocked by a wall leaves the
point where it was ("stay"), so candidates pile up in front of walls, and an inverse-density weight that
favours the low-density band along a wall keeps them there. The reference is a uniform sample of the free
space (rejection sampling). Writes OUT.json, OUT.md and OUT.png (the share per setting).
"""

from __future__ import annotations

import argparse
import dataclasses
import time


import numpy as np  # noqa: E402

VARIANTS = {
    "maze defaults (temperature 1, log-weights capped at median + 3)": {},
    "temperature 0.5": {"temperature": 0.5},
    "adaptive tempering (ESS >= 0.5 of the candidates)": {"min_ess_fraction": 0.5, "max_log_weight_ratio": None},
}


def wall_distance(xy: np.ndarray, walls: np.ndarray, half: float = 100.0) -> np.ndarray:
    """(n,) distance of each point (n, 2) to the nearest wall rectangle (x0, y0, x1, y1) or edge of the
    square [-half, half]^2 (0 inside a wall)."""
    dx = np.maximum(np.maximum(walls[None, :, 0] - xy[:, None, 0], 0.0), xy[:, None, 0] - walls[None, :, 2])
    dy = np.maximum(np.maximum(walls[None, :, 1] - xy[:, None, 1], 0.0), xy[:, None, 1] - walls[None, :, 3])
    to_walls = np.sqrt(dx**2 + dy**2).min(1)
    to_edges = (half - np.abs(xy)).min(1)
    return np.minimum(to_walls, to_edges)


def uniform_free(env, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points drawn uniformly over the maze's free space."""
    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform(-100.0, 100.0, size=(4 * n, 2)).astype(np.float32)
        out.append(p[~np.asarray(env.in_wall(p))])
    return np.concatenate(out)[:n]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="benchmarks/results/maze_wall_share_cpu", help="output path without extension")
    p.add_argument("--num-states", type=int, default=2048, help="N")
    p.add_argument("--horizon", type=int, default=1000, help="T (the main job's)")
    p.add_argument("--within", type=float, default=1.0, help="distance to a wall that counts as against it")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    from chronogem.files import write_json
    from chronogem.report import device_name
    from chronogem import bridge, envs
    from chronogem.cpu_threads import set_torch_cpu_threads
    from chronogem.explorer import Explorer, env_config
    from chronogem.plots import bar_chart
    from chronogem.report import markdown_table

    set_torch_cpu_threads(bridge.learner_device())  # torch beside JAX on a CPU: see chronogem.cpu_threads
    env = envs.make("maze")
    walls = np.asarray(env.walls, np.float64)
    rows = [{"setting": "uniform over the free space", "share": float(np.mean(
        wall_distance(uniform_free(env, args.num_states, args.seed).astype(np.float64), walls) <= args.within))}]
    for name, fields in VARIANTS.items():
        config = dataclasses.replace(env_config("maze", num_states=args.num_states, horizon=args.horizon,
                                                seed=args.seed), **fields)
        t0 = time.perf_counter()
        result = Explorer(env, config).run(progress=False)
        xy = np.asarray(env.root_xy(result.states), np.float64)
        rows.append({"setting": name, "share": float(np.mean(wall_distance(xy, walls) <= args.within)),
                     "top_left_share": env.room_shares(result.states.obs)["top_left"], "wall_s": time.perf_counter() - t0,
                     "fields": {k: v for k, v in fields.items()}})
        print(rows[-1], flush=True)
    result = {"device": device_name(), "num_states": args.num_states, "horizon": args.horizon, "within": args.within,
              "seed": args.seed, "rows": rows}
    write_json(args.out + ".json", result, sort_keys=True)
    md = [f"# ChronoGEM's maze states against walls: {device_name()}\n",
          f"Default layout, N = {args.num_states}, K = 4, T = {args.horizon}, seed {args.seed}: the share of final "
          f"states within {args.within:g} of a wall or of the square's edge.\n",
          markdown_table(["setting", f"share within {args.within:g} of a wall", "share in the top-left room",
                          "wall time (s)"],
                         [[r["setting"], r["share"], r.get("top_left_share", ""), r.get("wall_s", "")] for r in rows])]
    from chronogem.files import write_text

    write_text(args.out + ".md", "\n".join(md))
    bar_chart(args.out + ".png", [r["setting"].split(" (")[0] for r in rows], [r["share"] for r in rows],
              ylabel=f"share within {args.within:g} of a wall", title=f"maze, N = {args.num_states}, T = {args.horizon}")
    print("\n".join(md))


if __name__ == "__main__":
    main()
