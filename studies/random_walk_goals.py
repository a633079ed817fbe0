"""A random-walk goal set for C3PO (the paper's baseline data): the final states of N uniform random walks
of T steps, in ChronoGEM's goal format (``chronogem.dataset``), with the interaction count N * T.

    python studies/random_walk_goals.py --env hopper --num-states 16384 --out benchmarks/results/random_walk_hopper_goals.npz
"""

from __future__ import annotations

import argparse



def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", required=True, help="a registered env")
    p.add_argument("--num-states", type=int, default=2**14, help="N: walks, one goal each (default 2^14)")
    p.add_argument("--horizon", type=int, default=128, help="T: steps per walk (default 128, ChronoGEM's)")
    p.add_argument("--chunk-size", type=int, default=4096, help="walks simulated at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="goal file to write (.npz)")
    args = p.parse_args()

    import chronogem  # noqa: F401  (JAX's memory setting first)
    from chronogem import envs
    from chronogem.baselines.random_walk import RandomWalkConfig, random_walk_goals, save_random_walk

    env = envs.make(args.env)
    cfg = RandomWalkConfig(num_states=args.num_states, horizon=args.horizon, chunk_size=args.chunk_size, seed=args.seed)
    state, info = random_walk_goals(env, cfg)
    save_random_walk(args.out, args.env, state, cfg, extra={"wall_s": info["wall_s"]})
    print(f"{args.env}: {info['num_states']} random-walk goals, {info['interactions']} interactions, "
          f"{info['wall_s']:.0f} s; wrote {args.out}")


if __name__ == "__main__":
    main()
