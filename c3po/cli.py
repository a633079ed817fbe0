"""`c3po ...`: the command line.

    c3po train --env NAME --goals FILE --out DIR [--steps N] [--resume] [--device D] [any C3POConfig field]

Every field of ``C3POConfig`` is an option (``--num-envs``, ``--initial-eps``, ...; ``--steps`` is
``--total-env-steps``); its docstring is the option's help. The goal file is checked (exists, is a goal
dataset, is for ``--env``) before anything is built or compiled. ``--resume`` continues the run in
``--out`` from its checkpoint with its saved config; options given on the command line may change only the
fields listed in ``c3po.train.RESUMABLE_FIELDS``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any, Callable

from chronogem.cli import field_docs


def _tuple_of(kind: Callable[[str], Any]) -> Callable[[str], tuple]:
    def parse(text: str) -> tuple:
        try:
            return tuple(kind(v) for v in text.replace(" ", "").split(",") if v)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected comma-separated values, got {text!r}") from err
    return parse


def _optional_float(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


# The option parser of each annotation used in C3POConfig (annotations are strings: postponed evaluation).
_PARSERS: dict[str, Callable[[str], Any]] = {
    "int": int, "float": float, "str": str, "float | None": _optional_float,
    "tuple[int, ...]": _tuple_of(int), "tuple[float, ...]": _tuple_of(float),
}


def add_config_options(parser: argparse.ArgumentParser, cls: type) -> None:
    """One option per field of the dataclass ``cls``, default None (= not given), help from its docstring;
    booleans get --name / --no-name, tuples take comma-separated values."""
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        default = ",".join(map(str, f.default)) if isinstance(f.default, tuple) else f.default
        help_text = (docs.get(f.name, "") + f" (default: {default})").replace("%", "%%")
        names = [flag, "--steps"] if f.name == "total_env_steps" else [flag]
        if f.type == "bool":
            parser.add_argument(*names, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                                help=help_text)
        elif f.type in _PARSERS:
            parser.add_argument(*names, dest=f.name, type=_PARSERS[f.type], default=None, help=help_text)
        else:  # a new field type must get a parser here, not be skipped silently
            raise TypeError(f"no command-line parser for {cls.__name__}.{f.name}: {f.type}")


def _parse_overrides(text: str) -> dict[str, Any]:
    """'start_noise=0.5,iterations=4' -> {"start_noise": 0.5, "iterations": 4} (values as JSON if they parse)."""
    out: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"expected name=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def cmd_train(args: argparse.Namespace) -> int:
    from chronogem import envs
    from chronogem.dataset import load_goals

    if args.env not in envs.NAMES:
        return _error(f"unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}")
    try:  # everything about the goal file, before anything is built or compiled
        goals = load_goals(args.goals, env=args.env)
    except (FileNotFoundError, ValueError) as err:
        return _error(str(err))

    from c3po.train import C3POConfig, Trainer, read_checkpoint_config

    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(C3POConfig) if getattr(args, f.name) is not None}
    try:
        base = read_checkpoint_config(args.out) if args.resume else C3POConfig()
        config = dataclasses.replace(base, **given)
        trainer = Trainer(args.env, goals, args.out, config, resume=args.resume, device=args.device,
                          env_overrides=_parse_overrides(args.env_overrides) if args.env_overrides else None)
    except (FileNotFoundError, FileExistsError, ValueError, TypeError) as err:
        return _error(str(err))
    print(f"C3PO on {args.env}: {len(trainer.train_goals)} training goals, {config.num_envs} envs, "
          f"{config.total_env_steps} steps" + (f", resumed at {trainer.env_steps}" if args.resume else ""), flush=True)
    history = trainer.run(progress=not args.no_progress)
    last = history[-1] if history else {}
    print(json.dumps({k: last[k] for k in ("env_steps", "success_rate_running", "eps", "episode_return") if k in last}))
    if trainer.interrupted:
        print(f"interrupted: checkpoint written to {trainer.checkpoint_path}; continue with --resume", file=sys.stderr)
        return 130
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from chronogem.envs import NAMES
    from c3po.train import C3POConfig

    parser = argparse.ArgumentParser(prog="c3po", description="C3PO: goal-conditioned SAC on a goal dataset "
                                     "with the success-threshold curriculum.")
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser("train", help="train a goal-reaching policy; writes checkpoints, metrics and policy.pt")
    tr.add_argument("--env", required=True, help=f"environment, one of: {', '.join(NAMES)}")
    tr.add_argument("--goals", required=True, help="goal dataset (.npz written by `chronogem explore` or a baseline)")
    tr.add_argument("--out", required=True, help="run folder: checkpoint.pt, policy.pt, metrics.csv, tensorboard/")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    tr.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    tr.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                    help="env overrides (default: those the goal set was generated with; must agree with them)")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_options(tr, C3POConfig)
    tr.set_defaults(func=cmd_train)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
