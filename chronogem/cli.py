"""`chronogem ...`: the command line.

    chronogem explore [--env maze] [--num-states N] [--branching K] [--horizon T] [--seed S] [--out DIR] ...

Every field of ``ExplorerConfig`` is an option; its docstring is the option's help. Defaults depend on the
env: the maze gets a CPU-sized run, humanoid the paper's N = 2^15, K = 64 and torso prior, the other bodies
the paper's N = 2^17, K = 4, T = 128 with NSF at paper size.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time
from typing import Any

import numpy as np

import chronogem
from chronogem import bridge, cpu_threads, density, distributed, envs, errors
from chronogem.compare import CompareConfig, check_methods, run_compare
from chronogem.dataset import distinct_rows
from chronogem.explorer import (
    Explorer,
    ExplorerConfig,
    ExploreResult,
    StepStats,
    env_config,
    env_defaults,
    env_prior,
    save_result,
)
from chronogem.files import RUN_MANIFEST, check_output_folder, holds_run, recover_run_folder, run_folder, write_json
from chronogem.metrics import EntropyConfig
from chronogem.options import add_config_options, given_fields, parse_pairs
from chronogem.plots import maze_heatmap, sky_view
from chronogem.report import provenance


def explore_config(env_name: str, args: argparse.Namespace) -> ExplorerConfig:
    """The explorer's config: ExplorerConfig's defaults, the env's (``env_defaults``), the options given."""
    return env_config(env_name, **given_fields(args, ExplorerConfig))


def _log_line(s: StepStats) -> str:
    return (f"step {s.step:5d}  mean log-density {s.mean_log_prob:8.3f}  entropy {-s.mean_log_prob:8.3f}  "
            f"ESS {s.ess:9.0f}  max w {s.max_weight:.2e}  distinct {s.distinct}  diverged {s.invalid}  "
            f"rejected {s.rejected}  sim {s.sim_s:.3f}s fit {s.fit_s:.3f}s score {s.score_s:.3f}s "
            f"resample {s.resample_s:.3f}s")


def _summary(env_name: str, env: envs.Env, result: ExploreResult, wall: float) -> dict[str, Any]:
    totals = {k: sum(getattr(s, k) for s in result.stats) for k in ("sim_s", "fit_s", "score_s", "resample_s")}
    summary = {"env": env_name, "engine": env.engine, "interactions": result.interactions, "wall_s": wall,
               "entropy_estimate_last": -result.stats[-1].mean_log_prob,
               "distinct_states": len(distinct_rows(bridge.to_torch(result.states.obs))),
               "diverged_total": sum(s.invalid for s in result.stats), **totals}
    if envs.spec(env_name).rooms:
        summary["room_shares"] = env.room_shares(result.states.obs)
    return summary


def _write_outputs(folder: str, args: argparse.Namespace, env: envs.Env, config: ExplorerConfig,
                   result: ExploreResult, overrides: dict[str, Any], wall: float, min_torso: float | None) -> None:
    data_path = os.path.join(folder, "goals.npz")
    save_result(data_path, args.env, result, config, env_overrides=overrides, with_ancestry=not args.no_ancestry,
                extra={"wall_s": wall, "min_torso_height": min_torso, "engine": env.engine})
    xy = np.asarray(env.root_xy(result.states))
    title = f"ChronoGEM {args.env}: N={config.num_states} K={config.branching} T={config.horizon}"
    picture = os.path.join(folder, "heatmap.png")
    if envs.spec(args.env).rooms:
        maze_heatmap(picture, xy, env.walls, title)
    else:
        sky_view(picture, xy, title)
    summary = _summary(args.env, env, result, wall)
    write_json(os.path.join(folder, "summary.json"), summary)
    print(json.dumps(summary, indent=2))


def cmd_explore(args: argparse.Namespace) -> int:
    # Under torchrun: join the group before any device work (it picks this process's GPU); rank 0 alone
    # prints and writes files.
    dist = distributed.init()
    main = dist is None or dist.rank == 0
    if args.env not in envs.NAMES:
        print(f"error: unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}", file=sys.stderr)
        return 2
    overrides = dict(parse_pairs(args.env_overrides, "--env-overrides")) if args.env_overrides else {}
    config = explore_config(args.env, args)
    if config.density not in density.NAMES:
        print(f"error: unknown density model {config.density!r}; valid: {', '.join(density.NAMES)}", file=sys.stderr)
        return 2
    env = envs.make(args.env, **overrides)
    prior = env_prior(args.env, args.min_torso_height)
    min_torso = args.min_torso_height if args.min_torso_height is not None else envs.spec(args.env).min_torso_height
    distributed.shard(config.num_states, dist)
    check_output_folder(args.out)
    if main and not args.overwrite:
        recover_run_folder(args.out)
        if holds_run(args.out):
            print(f"error: {args.out} already holds a run; pass --overwrite to replace it, or choose another --out",
                  file=sys.stderr)
            return 2
    explorer = Explorer(env, config, prior=prior, device=args.device, dist=dist)  # a bad --device fails here
    errors.inputs_checked(args)
    record = {**provenance(), "engine": env.engine}
    with (run_folder(args.out, args.overwrite, "ChronoGEM run", record) if main
          else contextlib.nullcontext(None)) as folder:
        if main:
            print(f"ChronoGEM on {args.env}: N={config.num_states} K={config.branching} T={config.horizon} "
                  f"density={config.density}{dict(config.density_hparams)} resampling={config.resampling}"
                  + (f" prior: torso > {min_torso}" if prior else "") + (f" on {dist.world} processes" if dist else ""),
                  flush=True)
        threads = cpu_threads.set_torch_cpu_threads(explorer.device)
        if main and threads is not None:
            print(f"torch computes on {threads} CPU thread(s) (chronogem.cpu_threads)", flush=True)
        t0 = time.perf_counter()
        with open(os.path.join(folder, "log.jsonl") if main else os.devnull, "w") as log_file:
            def log(s: StepStats) -> None:
                log_file.write(json.dumps({**dataclasses.asdict(s), "entropy_estimate": -s.mean_log_prob}) + "\n")
                log_file.flush()  # a killed run's staging folder keeps its log up to its last step
                if main and args.log_every and (s.step % args.log_every == 0 or s.step == config.horizon):
                    print(_log_line(s), flush=True)

            result = explorer.run(progress=main and not args.no_progress, log=log)
        if main:
            _write_outputs(folder, args, env, config, result, overrides, time.perf_counter() - t0, min_torso)
    if main:
        print(f"wrote {args.out}: goals.npz, heatmap.png, log.jsonl, summary.json, {RUN_MANIFEST}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    if args.env not in envs.NAMES:
        print(f"error: unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}", file=sys.stderr)
        return 2
    given = given_fields(args, CompareConfig, skip=("env", "entropy"))  # --env: checked above
    if "methods" in given:
        check_methods(given["methods"])
    entropy = EntropyConfig() if args.entropy_epochs is None else EntropyConfig(epochs=args.entropy_epochs)
    config = CompareConfig(env=args.env, entropy=entropy, **given)
    cpu_threads.set_torch_cpu_threads(bridge.learner_device())
    overrides = dict(parse_pairs(args.env_overrides, "--env-overrides")) if args.env_overrides else {}
    summary = run_compare(config, args.out, explore_config(args.env, args), env_overrides=overrides,
                          progress=not args.no_progress, checked=lambda: errors.inputs_checked(args),
                          overwrite=args.overwrite, baselines_from=args.baselines_from)
    with open(os.path.join(args.out, "table.md")) as f:
        print(f.read())
    print(f"ordering by entropy: {' > '.join(summary['ordering_by_entropy'])}; wrote {args.out}")
    return 0


_ENV_HELP = f"environment, one of: {', '.join(envs.NAMES)} (default: maze)"
_CONFIG_NOTE = ("The explorer's options show the maze's defaults; the bodies take ExplorerConfig's own (the paper's: "
                "N = 2^17, K = 4, T = 128, NSF 8 x 512), humanoid N = 2^15 and K = 64.")


def _explore_parser(sub: Any) -> None:
    ex = sub.add_parser("explore", help="run ChronoGEM and write a goal dataset and a heatmap", description=_CONFIG_NOTE)
    ex.add_argument("--env", default="maze", help=_ENV_HELP)
    ex.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                    help="overrides passed to chronogem.envs.make (e.g. iterations=4; default: none)")
    ex.add_argument("--out", default="runs/explore",
                    help="output folder: goals.npz, heatmap.png, log.jsonl, summary.json (default: runs/explore)")
    ex.add_argument("--device", default=None, help="torch device of the density model (default: the GPU if "
                    "JAX runs on one, else the CPU)")
    ex.add_argument("--min-torso-height", type=float, default=None,
                    help="prior: zero weight for candidates whose torso is at or below this height "
                    "(default: 0.8 for humanoid, none otherwise; -1e10 disables)")
    ex.add_argument("--log-every", type=int, default=50,
                    help="print a log line every this many steps (0: never; default: 50)")
    ex.add_argument("--no-progress", action="store_true", help="no progress bar")
    ex.add_argument("--no-ancestry", action="store_true", help="do not store the trajectories' ancestry")
    ex.add_argument("--overwrite", action="store_true",
                    help="replace the run in --out (its files are replaced all at once, when the new run is complete)")
    add_config_options(ex, ExplorerConfig, defaults=env_defaults("maze"))
    ex.set_defaults(func=cmd_explore)


def _compare_parser(sub: Any) -> None:
    cp = sub.add_parser("compare", help="ChronoGEM against the random walk, RND and SMM: goal sets, entropy "
                        "table, box plots, heatmaps (resumable)", description=_CONFIG_NOTE)
    cp.add_argument("--env", default="maze", help=_ENV_HELP)
    cp.add_argument("--entropy-epochs", type=int, default=None,
                    help="epochs of the entropy estimate's fit (default: EntropyConfig's)")
    cp.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                    help="overrides passed to chronogem.envs.make (default: none)")
    cp.add_argument("--out", default="runs/compare",
                    help="output folder: goal sets, metrics, table, plots (default: runs/compare)")
    cp.add_argument("--no-progress", action="store_true", help="no progress bars")
    cp.add_argument("--overwrite", action="store_true",
                    help="start the comparison in --out again (its runs were made with other settings)")
    cp.add_argument("--baselines-from", default=None, metavar="DIR",
                    help="take the random walk's, RND's and SMM's runs that --out lacks from the comparison in DIR "
                    "(its settings must agree on everything they depend on: all but ChronoGEM's own options; "
                    "default: run them)")
    add_config_options(cp, CompareConfig, skip=("env", "entropy"))
    add_config_options(cp, ExplorerConfig, defaults=env_defaults("maze"))
    cp.set_defaults(func=cmd_compare)


def build_parser() -> argparse.ArgumentParser:
    parser = errors.Parser(prog="chronogem", description="ChronoGEM: uniform exploration by "
                           "inverse-density resampling.")
    sub = parser.add_subparsers(dest="command", required=True)
    _explore_parser(sub)
    _compare_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command's exit status: 0, or 2 for a bad input (one ``error:`` line, ``chronogem.errors``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    chronogem.enable_compilation_cache()  # MJX compiles once per machine, not once per run
    return errors.run(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
