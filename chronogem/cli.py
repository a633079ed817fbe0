"""`chronogem ...`: the command line.

    chronogem explore [--env maze] [--num-states N] [--branching K] [--horizon T] [--seed S] [--out DIR] ...

Every field of ``ExplorerConfig`` is an option; its docstring is the option's help. Defaults depend on the
env: the maze gets a CPU-sized run, humanoid the paper's N = 2^15, K = 64 and torso prior, the other bodies
the paper's N = 2^17, K = 4, T = 128 with NSF at paper size.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import os
import sys
import textwrap
import time
from typing import Any

from chronogem import errors

# Per-env defaults on top of ExplorerConfig's (which are the paper's for the bodies).
ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    # CPU-sized (8.5 minutes on 2 cores at T = 1000), chosen by measurement on the default layout (README,
    # benchmarks/results/explore_maze_cpu/): fitting the flow 4 epochs per step instead of 1 stops the
    # population swinging between rooms, systematic resampling and bounded log-weights stop it collapsing;
    # T = 1000 is the paper's horizon.
    "maze": dict(num_states=2048, branching=4, horizon=1000, resampling="systematic", max_log_weight_ratio=3.0,
                 min_ess_fraction=None,
                 fit_epochs=4, density_hparams=(("hidden_features", 32), ("num_layers", 3), ("backend", "nflows")), lr=1e-3,
                 batch_size=2048),
    "humanoid": dict(num_states=2**15, branching=64),
}
ENV_PRIORS: dict[str, float] = {"humanoid": 0.8}  # minimum torso height (the paper's humanoid prior)


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass (the string literal after the annotation)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _parse_pairs(text: str, option: str | None = None) -> tuple[tuple[str, Any], ...]:
    """'hidden_features=64,num_layers=4' -> (("hidden_features", 64), ("num_layers", 4)); ``option`` names
    the option in the error (argparse names the ones it parses itself)."""
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"{option + ': ' if option else ''}expected name=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            val: Any = json.loads(v)
        except json.JSONDecodeError:
            val = v
        out.append((k.strip(), val))
    return tuple(out)


_NONE = "none"  # an option given as "none": the field is set to None (an option not given stays None)


def _optional_float(text: str) -> float | str:
    return _NONE if text.lower() == "none" else float(text)


def _boolean(text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _add_config_options(parser: argparse.ArgumentParser, cls: type) -> None:
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        help_text = docs.get(f.name, "") + " (default: per env, else %s)" % (f.default,)
        help_text = help_text.replace("%", "%%")
        if f.name == "density_hparams":
            parser.add_argument(flag, type=_parse_pairs, default=None, metavar="NAME=VALUE,...", help=help_text)
        elif f.name in ("max_log_weight_ratio", "min_ess_fraction"):  # float | None: "none" switches it off
            parser.add_argument(flag, type=_optional_float, default=None, metavar="FLOAT|none", help=help_text)
        elif f.name == "resampling":
            parser.add_argument(flag, choices=["multinomial", "systematic"], default=None, help=help_text)
        elif isinstance(f.default, bool):
            parser.add_argument(flag, type=_boolean, default=None, metavar="true|false", help=help_text)
        else:
            parser.add_argument(flag, type=type(f.default), default=None, help=help_text)


def explore_config(env_name: str, args: argparse.Namespace):
    from chronogem.explorer import ExplorerConfig

    values = dict(ENV_DEFAULTS.get(env_name, {}))
    for f in dataclasses.fields(ExplorerConfig):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = None if v is _NONE else v
    return ExplorerConfig(**values)


def cmd_explore(args: argparse.Namespace) -> int:
    import numpy as np

    import chronogem  # noqa: F401  (JAX memory setting before JAX starts)
    from chronogem import distributed, envs
    from chronogem.explorer import Explorer, save_result, torso_above
    from chronogem.plots import maze_heatmap, sky_view

    # Under torchrun: join the group before any device work (it picks this process's GPU); rank 0 alone
    # prints and writes files.
    dist = distributed.init()
    main = dist is None or dist.rank == 0
    if args.env not in envs.NAMES:
        print(f"error: unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}", file=sys.stderr)
        return 2
    overrides = dict(_parse_pairs(args.env_overrides, "--env-overrides")) if args.env_overrides else {}
    config = explore_config(args.env, args)
    from chronogem import density

    if config.density not in density.NAMES:
        print(f"error: unknown density model {config.density!r}; valid: {', '.join(density.NAMES)}", file=sys.stderr)
        return 2
    env = envs.make(args.env, **overrides)
    min_torso = args.min_torso_height if args.min_torso_height is not None else ENV_PRIORS.get(args.env)
    prior = torso_above(min_torso) if min_torso is not None and min_torso > -1e9 else None
    try:
        distributed.shard(config.num_states, dist)
    except ValueError as err:
        if errors.debugging(args):  # --debug: the traceback instead of the line
            raise
        print(f"error: {err}", file=sys.stderr)
        return 2
    explorer = Explorer(env, config, prior=prior, device=args.device, dist=dist)  # a bad --device fails here
    errors.inputs_checked(args)
    if main:
        os.makedirs(args.out, exist_ok=True)
    log_path = os.path.join(args.out, "log.jsonl")
    if main:
        print(f"ChronoGEM on {args.env}: N={config.num_states} K={config.branching} T={config.horizon} "
          f"density={config.density}{dict(config.density_hparams)} resampling={config.resampling}"
          + (f" prior: torso > {min_torso}" if prior else "")
          + (f" on {dist.world} processes" if dist else ""), flush=True)
    t0 = time.perf_counter()
    with open(log_path + ".tmp" if main else os.devnull, "w") as log_file:
        def log(s):
            line = dataclasses.asdict(s)
            line["entropy_estimate"] = -s.mean_log_prob
            log_file.write(json.dumps(line) + "\n")
            if main and args.log_every and (s.step % args.log_every == 0 or s.step == config.horizon):
                print(f"step {s.step:5d}  mean log-density {s.mean_log_prob:8.3f}  entropy {-s.mean_log_prob:8.3f}  "
                      f"ESS {s.ess:9.0f}  max w {s.max_weight:.2e}  diverged {s.invalid}  rejected {s.rejected}  "
                      f"sim {s.sim_s:.3f}s fit {s.fit_s:.3f}s score {s.score_s:.3f}s resample {s.resample_s:.3f}s",
                      flush=True)

        result = explorer.run(progress=main and not args.no_progress, log=log)
    wall = time.perf_counter() - t0
    if not main:
        return 0
    os.replace(log_path + ".tmp", log_path)
    data_path = os.path.join(args.out, "goals.npz")
    save_result(data_path, args.env, result, config, env_overrides=overrides,
                with_ancestry=not args.no_ancestry, extra={"wall_s": wall, "min_torso_height": min_torso})
    xy = np.asarray(env.root_xy(result.states))
    title = f"ChronoGEM {args.env}: N={config.num_states} K={config.branching} T={config.horizon}"
    picture = os.path.join(args.out, "heatmap.png")
    if args.env == "maze":
        maze_heatmap(picture, xy, env.walls, title)
    else:
        sky_view(picture, xy, title)
    totals = {k: sum(getattr(s, k) for s in result.stats) for k in ("sim_s", "fit_s", "score_s", "resample_s")}
    summary = {"env": args.env, "interactions": result.interactions, "wall_s": wall,
               "entropy_estimate_last": -result.stats[-1].mean_log_prob,
               "diverged_total": sum(s.invalid for s in result.stats), **totals}
    if args.env == "maze":
        rooms = np.asarray(env.room_index(result.states.obs))
        summary["room_shares"] = {n: float(np.mean(rooms == i)) for i, (n, _) in enumerate(env.config.rooms)}
    with open(os.path.join(args.out, "summary.json.tmp"), "w") as f:
        json.dump(summary, f, indent=2)
    os.replace(os.path.join(args.out, "summary.json.tmp"), os.path.join(args.out, "summary.json"))
    print(json.dumps(summary, indent=2))
    print(f"wrote {data_path}, {picture}, {log_path}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    import chronogem  # noqa: F401  (JAX memory setting before JAX starts)
    from chronogem import envs
    from chronogem.compare import CompareConfig, check_methods, run_compare
    from chronogem.metrics import EntropyConfig

    if args.env not in envs.NAMES:
        print(f"error: unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}", file=sys.stderr)
        return 2
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    try:
        check_methods(methods)
    except ValueError as err:
        if errors.debugging(args):  # --debug: the traceback instead of the line
            raise
        print(f"error: {err}", file=sys.stderr)
        return 2
    entropy = EntropyConfig() if args.entropy_epochs is None else EntropyConfig(epochs=args.entropy_epochs)
    config = CompareConfig(env=args.env, methods=methods, seeds=args.seeds, interactions=args.interactions,
                           entropy=entropy, learner_update_mode=args.learner_update_mode,
                           measure_states=args.measure_states, measure_device=args.measure_device)
    overrides = dict(_parse_pairs(args.env_overrides, "--env-overrides")) if args.env_overrides else {}
    summary = run_compare(config, args.out, explore_config(args.env, args), env_overrides=overrides,
                          progress=not args.no_progress, checked=lambda: errors.inputs_checked(args))
    with open(os.path.join(args.out, "table.md")) as f:
        print(f.read())
    print(f"ordering by entropy: {' > '.join(summary['ordering_by_entropy'])}; wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from chronogem.agents import AUTO, UPDATE_MODES
    from chronogem.envs import NAMES
    from chronogem.explorer import ExplorerConfig

    parser = errors.Parser(prog="chronogem", description="ChronoGEM: uniform exploration by "
                           "inverse-density resampling.")
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("explore", help="run ChronoGEM and write a goal dataset and a heatmap",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ex.add_argument("--env", default="maze", help=f"environment, one of: {', '.join(NAMES)}")
    ex.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                    help="overrides passed to chronogem.envs.make (e.g. iterations=4)")
    ex.add_argument("--out", default="runs/explore", help="output folder: goals.npz, heatmap.png, log.jsonl")
    ex.add_argument("--device", default=None, help="torch device of the density model (default: the GPU if "
                    "JAX runs on one, else the CPU)")
    ex.add_argument("--min-torso-height", type=float, default=None,
                    help="prior: zero weight for candidates whose torso is at or below this height "
                    "(default: 0.8 for humanoid, none otherwise; -1e10 disables)")
    ex.add_argument("--log-every", type=int, default=50, help="print a log line every this many steps (0: never)")
    ex.add_argument("--no-progress", action="store_true", help="no progress bar")
    ex.add_argument("--no-ancestry", action="store_true", help="do not store the trajectories' ancestry")
    _add_config_options(ex, ExplorerConfig)
    ex.set_defaults(func=cmd_explore)

    cp = sub.add_parser("compare", help="ChronoGEM against the random walk, RND and SMM: goal sets, entropy "
                        "table, box plots, heatmaps (resumable)", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    cp.add_argument("--env", default="maze", help=f"environment, one of: {', '.join(NAMES)}")
    cp.add_argument("--methods", default="chronogem,random,rnd,smm", help="comma-separated methods")
    cp.add_argument("--seeds", type=int, default=3, help="seeds per method")
    cp.add_argument("--interactions", type=int, default=None,
                    help="environment steps per baseline (default: ChronoGEM's K*N*T)")
    cp.add_argument("--entropy-epochs", type=int, default=None, help="epochs of the entropy estimate's fit")
    cp.add_argument("--measure-states", type=int, default=None,
                    help="states of each goal set the metrics see (a fixed random subset of a larger set, so every "
                    "method is measured at one size); unset: ChronoGEM's N")
    cp.add_argument("--measure-device", default=None,
                    help="torch device of the entropy estimate's fit (e.g. cpu, cuda:0); unset: the GPU if torch "
                    "sees one, else the CPU")
    cp.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                    help="overrides passed to chronogem.envs.make")
    cp.add_argument("--learner-update-mode", default=None, choices=(AUTO,) + UPDATE_MODES,
                    help="how RND's and SMM's SAC updates run; unset: the baselines' own (auto: one CUDA graph "
                    "per iteration on a GPU, eager on a CPU)")
    cp.add_argument("--out", default="runs/compare", help="output folder (goal sets, metrics, table, plots)")
    cp.add_argument("--no-progress", action="store_true", help="no progress bars")
    _add_config_options(cp, ExplorerConfig)
    cp.set_defaults(func=cmd_compare)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command's exit status: 0, or 2 for a bad input (one ``error:`` line, ``chronogem.errors``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    import chronogem

    chronogem.enable_compilation_cache()  # MJX compiles once per machine, not once per run
    return errors.run(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
