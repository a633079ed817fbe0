"""`c3po ...`: the command line.

    c3po train --env NAME --goals FILE --out DIR [--steps N] [--resume] [--device D] [any C3POConfig field]

Every field of ``C3POConfig`` is an option (``--num-envs``, ``--initial-eps``, ...; ``--steps`` is
``--total-env-steps``); its docstring is the option's help. The goal file is checked (exists, is a goal
dataset, is for ``--env``) before anything is built or compiled. ``--resume`` continues the run in
``--out`` from its checkpoint with its saved config; options given on the command line may change only the
fields listed in ``c3po.train.RESUMABLE_FIELDS``.

    c3po evaluate --env NAME --policies NAME=DIR,... --eval-goals NAME=FILE,... --out DIR [--seeds 3] [...]

Cross-validation (``c3po.evaluate.cross_validate``): every policy on every evaluation goal set, written as
``table.md``, ``success_curves.png``, ``ewga.png`` and ``results.json`` under ``--out``. ``--eval-goals`` also
takes the output folder of ``chronogem compare`` (every ``goals/METHOD_seedS.npz`` in it). Policies, goal
files, their envs and env overrides are checked before anything is built or compiled (exit code 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from typing import Any, Callable

from chronogem import errors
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
            raise argparse.ArgumentTypeError(f"--env-overrides: expected name=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def _error(message: str) -> int:
    print(f"error: {errors.one_line(message)}", file=sys.stderr)
    return 2


def cmd_train(args: argparse.Namespace) -> int:
    from chronogem import distributed, envs
    from chronogem.dataset import load_goals

    if args.env not in envs.NAMES:
        return _error(f"unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}")
    try:  # everything about the goal file, before anything is built or compiled
        goals = load_goals(args.goals, env=args.env)
    except (FileNotFoundError, ValueError) as err:
        if errors.debugging(args):  # --debug: the traceback instead of the line
            raise
        return _error(str(err))
    # Under torchrun: join the process group before JAX or torch touch a device (it picks this process's GPU).
    dist = distributed.init()
    try:
        return _train(args, goals, dist)
    finally:
        if dist is not None:
            import torch.distributed

            torch.distributed.destroy_process_group()


def _train(args: argparse.Namespace, goals: Any, dist: Any) -> int:
    from c3po.train import C3POConfig, Trainer, read_checkpoint_config

    main = dist is None or dist.rank == 0
    say = print if main else (lambda *a, **k: None)
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(C3POConfig) if getattr(args, f.name) is not None}
    try:
        base = read_checkpoint_config(args.out) if args.resume else C3POConfig()
        config = dataclasses.replace(base, **given)
        trainer = Trainer(args.env, goals, args.out, config, resume=args.resume, device=args.device,
                          env_overrides=_parse_overrides(args.env_overrides) if args.env_overrides else None, dist=dist)
    except (FileNotFoundError, FileExistsError, ValueError, TypeError) as err:
        if errors.debugging(args):  # --debug: the traceback instead of the line
            raise
        return _error(str(err)) if main else 2
    say(f"C3PO on {args.env}: {len(trainer.train_goals)} training goals, {config.num_envs} envs, "
        f"{config.total_env_steps} steps" + (f", resumed at {trainer.env_steps}" if args.resume else "")
        + (f" on {dist.world} processes" if dist is not None else ""), flush=True)
    errors.inputs_checked(args)
    history = trainer.run(progress=not args.no_progress)
    last = history[-1] if history else {}
    say(json.dumps({k: last[k] for k in ("env_steps", "success_rate_running", "eps", "episode_return") if k in last}))
    if trainer.interrupted:
        if main:
            print(f"interrupted: checkpoint written to {trainer.checkpoint_path}; continue with --resume", file=sys.stderr)
        return 130
    say(f"wrote {args.out}")
    return 0


def _named(text: str, option: str, expand_folder: Callable[[str], dict[str, str]] | None = None) -> dict[str, str]:
    """'a=x,b=y' -> {"a": "x", "b": "y"}; an item without a name is named after its file (without the
    extension), or, for a folder that ``expand_folder`` knows, stands for the named files it holds."""
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        if "=" in item:
            name, path = (v.strip() for v in item.split("=", 1))
            found = {name: path}
        elif expand_folder is not None and os.path.isdir(os.path.join(item, "goals")):
            found = expand_folder(item)
        else:
            found = {os.path.splitext(os.path.basename(item.rstrip(os.sep)))[0]: item}
        for name, path in found.items():
            if not name or name in out:
                raise ValueError(f"{option}: {'an empty' if not name else 'a repeated'} name {name!r}")
            out[name] = path
    if not out:
        raise ValueError(f"{option}: nothing given")
    return out


def _from_training(given: Any, key: str, option: str, found: dict[str, dict[str, Any]], fallback: Any) -> Any:
    """An option's value: as given, else what every policy was trained with, else ``fallback``."""
    if given is not None:
        return given
    values = set(found[key].values())
    if len(values) > 1:
        raise ValueError(f"the policies were trained with different {key} ({found[key]}); give {option}")
    return values.pop() if values else fallback


def cmd_evaluate(args: argparse.Namespace) -> int:
    from chronogem import envs

    if args.env not in envs.NAMES:
        return _error(f"unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}")
    if args.seeds < 1:
        return _error(f"--seeds must be >= 1, got {args.seeds}")

    from c3po.evaluate import (EvalConfig, compare_eval_sets, eps_grid, plot_training_curves, prepare_inputs,
                               report_table, run_cross_validation, training_settings, write_report)
    from c3po.train import C3POConfig
    from chronogem.metrics import EntropyConfig

    try:  # everything about the inputs, before anything is built or compiled
        policies = _named(args.policies, "--policies")
        eval_sets = _named(args.eval_goals, "--eval-goals", compare_eval_sets)
        found = training_settings(policies)
        default = C3POConfig()
        entropy = EntropyConfig() if args.entropy_epochs is None else EntropyConfig(epochs=args.entropy_epochs)
        config = EvalConfig(
            episode_length=_from_training(args.episode_length, "episode_length", "--episode-length", found,
                                          default.episode_length),
            seeds=tuple(range(args.seeds)), eps_min=args.eps_min, eps_max=args.eps_max, num_eps=args.num_eps,
            num_train_goals=_from_training(args.num_train_goals, "num_train_goals", "--num-train-goals", found,
                                           default.num_train_goals),
            num_eval_goals=_from_training(args.num_eval_goals, "num_eval_goals", "--num-eval-goals", found,
                                          default.num_eval_goals),
            split_seed=_from_training(args.split_seed, "seed", "--split-seed", found, default.seed),
            whole_file=args.whole_file, entropy=entropy, entropy_of=args.entropy_of)
        entropies = None
        if args.entropies:
            try:
                entropies = {k: float(v) for k, v in _named(args.entropies, "--entropies").items()}
            except ValueError as err:
                raise ValueError(f"--entropies: expected NAME=NATS,..., got {args.entropies!r} ({err})") from err
            unknown, missing = sorted(set(entropies) - set(eval_sets)), sorted(set(eval_sets) - set(entropies))
            if unknown or missing:
                raise ValueError(f"--entropies must name every evaluation set ({', '.join(eval_sets)}) and no "
                                 f"other: unknown {unknown}, missing {missing}")
        inputs = prepare_inputs(args.env, policies, eval_sets, config)
        eps_grid(args.env, config.eps_min, config.eps_max, config.num_eps)  # a bad grid fails now, not after rollouts
    except (FileNotFoundError, ValueError) as err:
        if errors.debugging(args):  # --debug: the traceback instead of the line
            raise
        return _error(str(err))
    print(f"C3PO evaluation on {args.env}: {len(policies)} policies x {len(eval_sets)} evaluation sets "
          f"({', '.join(f'{k} {len(v)}' for k, v in inputs.eval_goals.items())} goals), {args.seeds} seed(s), "
          f"{config.episode_length} steps", flush=True)
    errors.inputs_checked(args)
    results = run_cross_validation(inputs, config, entropies, device=args.device, log=print)
    write_report(args.out, results)
    runs = {k: v if os.path.isdir(v) else os.path.dirname(v) for k, v in policies.items()}
    runs = {k: v for k, v in runs.items() if os.path.isfile(os.path.join(v, "metrics.csv"))}
    if runs:  # policies given as run folders: their training curves side by side
        plot_training_curves(os.path.join(args.out, "training_curves.png"), runs, f"C3PO training on {args.env}")
    print(report_table(results))
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from chronogem.envs import NAMES
    from c3po.train import C3POConfig

    parser = errors.Parser(prog="c3po", description="C3PO: goal-conditioned SAC on a goal dataset "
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

    ev = sub.add_parser("evaluate", help="cross-validate policies on evaluation goal sets: success-vs-eps curves, "
                        "AUC matrix, EWGA")
    ev.add_argument("--env", required=True, help=f"environment, one of: {', '.join(NAMES)}")
    ev.add_argument("--policies", required=True, metavar="NAME=DIR,...",
                    help="C3PO run folders (or policy.pt files), each with a name")
    ev.add_argument("--eval-goals", required=True, metavar="NAME=FILE,...",
                    help="goal datasets to evaluate on, each with a name; a `chronogem compare` output folder "
                    "stands for all its goals/METHOD_seedS.npz")
    ev.add_argument("--out", required=True, help="report folder: table.md, success_curves.png, ewga.png, results.json")
    ev.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 of the reset distribution (default: 3)")
    ev.add_argument("--episode-length", type=int, default=None,
                    help="steps per episode (default: the policies' training episode length, else 128)")
    ev.add_argument("--eps-min", type=float, default=None,
                    help="smallest threshold of the curves (default: maze 1e-2, bodies 1e-3, squared distance)")
    ev.add_argument("--eps-max", type=float, default=None,
                    help="largest threshold of the curves (default: maze 1e3, bodies 10)")
    ev.add_argument("--num-eps", type=int, default=33, help="log-spaced thresholds (default: 33)")
    ev.add_argument("--whole-file", action="store_true",
                    help="evaluate on every goal of each file, not on its evaluation split")
    ev.add_argument("--num-train-goals", type=int, default=None,
                    help="the split's training size (default: the policies' training value, else 4096)")
    ev.add_argument("--num-eval-goals", type=int, default=None,
                    help="evaluation goals per file (default: the policies' training value, else 128)")
    ev.add_argument("--split-seed", type=int, default=None,
                    help="seed of the split (default: the policies' training seed, else 0)")
    ev.add_argument("--entropy-of", choices=("eval", "file"), default="eval",
                    help="entropy of each set's evaluation goals (default) or of its whole goal file")
    ev.add_argument("--entropy-epochs", type=int, default=None, help="epochs of the entropy estimate's fit")
    ev.add_argument("--entropies", default="", metavar="NAME=NATS,...",
                    help="entropies of the evaluation sets, instead of estimating them")
    ev.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    ev.set_defaults(func=cmd_evaluate)

    from c3po.imitation import add_imitate_parser

    add_imitate_parser(sub)

    rd = sub.add_parser("render", help="pictures of a policy on a body: the frame closest to each of several "
                        "held-out goals with the goal pose in red (goal_frames.png), and a video of it reaching them "
                        "in turn")
    rd.add_argument("--env", required=True, help="body (not the maze)")
    rd.add_argument("--policy", required=True, metavar="DIR", help="a `c3po train` output folder")
    rd.add_argument("--goals", required=True, metavar="FILE", help="goal file; goals come from its evaluation split")
    rd.add_argument("--out", required=True, metavar="DIR", help="output folder")
    rd.add_argument("--num-goals", type=int, default=8, help="goals to show (default: 8)")
    rd.add_argument("--steps", type=int, default=None, help="steps per episode (default: the policy's training T)")
    rd.add_argument("--seed", type=int, default=0, help="env seed of the start state (default: 0)")
    rd.add_argument("--no-video", action="store_true", help="only the picture")
    rd.set_defaults(func=cmd_render)
    return parser


def cmd_render(args: argparse.Namespace) -> int:
    from chronogem import envs
    from chronogem.dataset import load_goals, split

    if args.env not in envs.NAMES or args.env == "maze":
        return _error(f"render needs a body, one of: {', '.join(n for n in envs.NAMES if n != 'maze')}")
    if args.num_goals < 1:
        return _error(f"--num-goals must be >= 1, got {args.num_goals}")
    try:
        from c3po.evaluate import training_settings
        from c3po.policy import load_policy
        from c3po.train import C3POConfig

        policy = load_policy(args.policy)
        if policy.meta["env"] != args.env:
            raise ValueError(f"{args.policy} is a policy for {policy.meta['env']!r}, not {args.env!r}")
        goal_set = load_goals(args.goals, env=args.env)
        found = training_settings({"policy": args.policy})
        num_train = _from_training(None, "num_train_goals", "", found, C3POConfig.num_train_goals)
        num_eval = _from_training(None, "num_eval_goals", "", found, C3POConfig.num_eval_goals)
        _, held_out = split(goal_set, num_train, num_eval, seed=_from_training(None, "seed", "", found, 0))
        if "qpos" not in held_out.physics:
            raise ValueError(f"{args.goals} holds no qpos for its goals: cannot draw their poses")
    except (FileNotFoundError, ValueError) as err:
        if errors.debugging(args):  # --debug: the traceback instead of the line
            raise
        return _error(str(err))
    from c3po.render import policy_goal_frames, policy_video

    env = envs.make(args.env, **dict(policy.meta.get("env_overrides") or {}))
    k = min(args.num_goals, len(held_out))
    goals = {"obs": held_out.obs[:k].numpy(), "qpos": held_out.physics["qpos"][:k].numpy()}
    steps = _from_training(args.steps, "episode_length", "--steps", found, C3POConfig.episode_length)
    errors.inputs_checked(args)
    os.makedirs(args.out, exist_ok=True)
    frames = policy_goal_frames(env, policy, goals, os.path.join(args.out, "goal_frames.png"), steps=steps,
                                seed=args.seed)
    print(f"goal_frames.png: {k} held-out goals, closest squared distances "
          + ", ".join(f"{d:.3g}" for d in frames["distance"]))
    if not args.no_video:
        path = policy_video(env, policy, goals, os.path.join(args.out, "reaching.mp4"), seed=args.seed,
                            steps_per_goal=steps)
        print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command's exit status: 0, 130 for an interrupted training, or 2 for a bad input (one ``error:``
    line, ``chronogem.errors``)."""
    args = build_parser().parse_args(argv)
    import chronogem

    chronogem.enable_compilation_cache()  # MJX compiles once per machine, not once per run
    return errors.run(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
