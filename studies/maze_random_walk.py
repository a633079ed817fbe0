"""Where uniform random walkers end up in the default maze: the fraction in each room after T steps.

    python studies/maze_random_walk.py --out benchmarks/results

Not a timing; any machine gives the same numbers for the same seed.
"""

from __future__ import annotations

import argparse
import os



def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num", type=int, default=1024, help="walkers")
    p.add_argument("--steps", nargs="+", type=int, default=[1000, 4000])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args()

    import jax

    import chronogem  # noqa: F401
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import markdown_table
    from chronogem import envs
    from chronogem.envs.maze import random_walk_room_fractions

    maze = envs.make("maze")
    results = {t: random_walk_room_fractions(maze, jax.random.key(args.seed), args.num, t) for t in args.steps}
    names = list(next(iter(results.values())))
    write_json(os.path.join(args.out, "maze_random_walk.json"),
               {"num": args.num, "seed": args.seed, "fractions_by_steps": results}, sort_keys=True)
    md = (f"# Uniform random walk in the default maze\n\n{args.num} walkers from the start point, seed "
          f"{args.seed}: fraction ending in each room.\n\n"
          + markdown_table(["steps"] + names, [[t] + [results[t][n] for n in names] for t in args.steps]))
    write_atomic(os.path.join(args.out, "maze_random_walk.md"), md)
    print(md)


if __name__ == "__main__":
    main()
