"""ChronoGEM end to end at a given scale, with its time split, and the explorer's simulation overhead
against the raw env step at batch N*K measured in the same process.

    python benchmarks/explore_scale.py --env ant --out benchmarks/results            # paper scale (GPU)
    python benchmarks/explore_scale.py --env maze --num-states 256 --horizon 5       # CPU smoke test

The explorer's simulation time per step (branch + step + validity checks, JAX) is compared with the
compiled ``env.step`` alone on the same batch size (N*K states, fixed actions), timed after compilation
with ``block_until_ready``; their ratio is the overhead of branching and bookkeeping. Writes
``explore_scale_ENV_TAG.json``/``.md`` and the heatmap of the final states.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time



def raw_step_time(env, cfg, steps: int) -> float:
    """Seconds per compiled ``env.step`` at batch N*K (fixed actions), after two warm-up steps."""
    import jax

    from chronogem import envs

    step = jax.jit(env.step)
    state = envs.replicate(jax.jit(lambda k: env.reset(k, cfg.num_states))(jax.random.key(1)), cfg.branching)
    action = envs.uniform_actions(env, jax.random.key(2), cfg.num_states * cfg.branching)
    for _ in range(2):
        state = step(state, action)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(steps):
        state = step(state, action)
    jax.block_until_ready(state)
    return (time.perf_counter() - t0) / steps


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="ant")
    p.add_argument("--num-states", type=int, default=None, help="N (default: the env's default)")
    p.add_argument("--branching", type=int, default=None, help="K (default: the env's default)")
    p.add_argument("--horizon", type=int, default=None, help="T (default: the env's default)")
    p.add_argument("--raw-steps", type=int, default=20, help="timed raw env steps at batch N*K (0: skip)")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="more ExplorerConfig overrides, e.g. min_ess_fraction=none compile_density=false")
    p.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                   help="overrides passed to chronogem.envs.make (e.g. engine=mujoco; default: none)")
    p.add_argument("--save-goals", action="store_true", help="also write the final states as a goal set (no ancestry)")
    p.add_argument("--tag", default=None)
    p.add_argument("--out", default="benchmarks/results")
    return p


def _config(args: argparse.Namespace):
    """The env's defaults, then N, K, T and ``--set``'s FIELD=VALUE pairs (Python literals, none, true/false)."""
    import ast

    from chronogem.explorer import ExplorerConfig, env_defaults

    values = env_defaults(args.env)
    for field, v in (("num_states", args.num_states), ("branching", args.branching), ("horizon", args.horizon)):
        if v is not None:
            values[field] = v
    for item in args.set:
        field, _, text = item.partition("=")
        values[field] = None if text.lower() == "none" else (
            text.lower() == "true" if text.lower() in ("true", "false") else ast.literal_eval(text))
    return ExplorerConfig(**values)


def _record(args: argparse.Namespace, env, cfg, result, wall: float, raw_step_s: float, dev: str) -> dict:
    import numpy as np

    stats = result.stats[1:] if len(result.stats) > 1 else result.stats  # step 1 includes compilation
    split = {k: float(np.mean([getattr(s, k) for s in stats])) for k in ("sim_s", "fit_s", "score_s", "resample_s")}
    return {
        "env": args.env, "engine": env.engine, "device": dev, "config": dataclasses.asdict(cfg),
        "interactions": result.interactions,
        "wall_s": wall, "per_step_mean_after_step_1": split, "raw_env_step_s_at_NK": raw_step_s,
        "sim_overhead_ratio": split["sim_s"] / raw_step_s,
        "entropy_estimate_last": -result.stats[-1].mean_log_prob,
        "diverged_total": sum(s.invalid for s in result.stats), "rejected_total": sum(s.rejected for s in result.stats),
        "ess_last": result.stats[-1].ess,
        "ess_median": float(np.median([s.ess for s in result.stats])),
        "exponent_median": float(np.median([s.exponent for s in result.stats])),
        "unique_final_states": int(len(np.unique(np.asarray(result.states.obs), axis=0))),
        "root_xy_std": np.asarray(env.root_xy(result.states)).std(0).tolist(),
    }


def main() -> None:
    args = _parser().parse_args()

    import jax
    import numpy as np

    import chronogem  # noqa: F401
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table
    from chronogem import envs
    from chronogem.explorer import Explorer, env_prior, save_result
    from chronogem.plots import maze_heatmap, sky_view

    from chronogem.options import parse_pairs

    cfg = _config(args)
    overrides = dict(parse_pairs(args.env_overrides, "--env-overrides")) if args.env_overrides else {}
    env = envs.make(args.env, **overrides)
    prior = env_prior(args.env)
    tag = args.tag or ("gpu" if jax.devices()[0].platform == "gpu" else "cpu")
    dev = device_name()
    # Raw env step at batch N*K, same process, after compilation.
    raw_step_s = raw_step_time(env, cfg, args.raw_steps) if args.raw_steps > 0 else float("nan")
    t0 = time.perf_counter()
    result = Explorer(env, cfg, prior=prior).run(progress=True)
    wall = time.perf_counter() - t0
    record = _record(args, env, cfg, result, wall, raw_step_s, dev)
    split = record["per_step_mean_after_step_1"]
    base = os.path.join(args.out, f"explore_scale_{args.env}_{tag}")
    if args.save_goals:
        save_result(base + "_goals.npz", args.env, result, cfg, env_overrides=overrides, with_ancestry=False)
    write_json(base + ".json", record, sort_keys=True)
    rows = [[k.replace("_s", ""), v] for k, v in split.items()] + [["raw env step at N*K", raw_step_s]]
    md = (f"# ChronoGEM on {args.env} ({tag})\n\nDevice: **{dev}**, engine {env.engine}. N={cfg.num_states}, K={cfg.branching}, "
          f"T={cfg.horizon}, density {cfg.density} {dict(cfg.density_hparams)}; {result.interactions} interactions "
          f"(K*N*T); wall {wall:.1f} s including compilation; simulation overhead over the raw step "
          f"{record['sim_overhead_ratio']:.2f}x; {record['unique_final_states']} distinct final states, root (x, y) "
          f"std {np.round(record['root_xy_std'], 3).tolist()} m, median weight exponent {record['exponent_median']:.3g}, "
          f"median ESS {record['ess_median']:.0f}.\n\nMean seconds per step (steps 2..T):\n\n"
          + markdown_table(["part", "seconds"], rows))
    write_atomic(base + ".md", md)
    xy = np.asarray(env.root_xy(result.states))
    title = f"ChronoGEM {args.env}: N={cfg.num_states} K={cfg.branching} T={cfg.horizon} ({dev})"
    (maze_heatmap(base + ".png", xy, env.walls, title) if envs.spec(args.env).rooms else sky_view(base + ".png", xy, title))
    print(md)


if __name__ == "__main__":
    main()
