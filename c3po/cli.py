"""`c3po ...`: the command line.

    c3po train --env NAME --goals FILE --out DIR [--steps N] [--resume] [--device D] [any C3POConfig field]

Every field of ``C3POConfig`` is an option (``--num-envs``, ``--initial-eps``, ...; ``--steps`` is
``--total-env-steps``); its docstring is the option's help. The goal file is checked (exists, is a goal
dataset, is for ``--env``) before anything is built or compiled. ``--resume`` continues the run in
``--out`` from its checkpoint with its saved config; options given on the command line may change only the
fields listed in ``c3po.train.RESUMABLE_FIELDS``.

    c3po evaluate --env NAME --policies NAME=DIR,... --eval-goals NAME=FILE,... --out DIR [--seeds 3] [...]

Cross-validation (``c3po.crossval.cross_validate``): every policy on every evaluation goal set, written as
``table.md``, ``success_curves.png``, ``ewga.png`` and ``results.json`` under ``--out``. ``--eval-goals`` also
takes the output folder of ``chronogem compare`` (every ``goals/METHOD_seedS.npz`` in it). Policies, goal
files, their envs and env overrides are checked before anything is built or compiled (exit code 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from typing import Any, Callable

import jax

import chronogem
from c3po.crossval import EvalConfig, compare_eval_sets, prepare_inputs, run_cross_validation, training_settings
from c3po.evaluate import eps_grid
from c3po import expert_run
from c3po.expert import EXPERT_MAY_DIFFER, REWARDED, ExpertConfig, load_expert, train_expert
from c3po.expert_run import DemoConfig, expert_command, summary_markdown
from c3po.imitation import StudyConfig, imitation_study, table_markdown
from c3po.policy import load_policy
from c3po.render import policy_goal_frames, policy_video, render_video
from c3po.report import plot_training_curves, report_table, write_report
from c3po.config import CPU_DEFAULTS, PAPER_SAC, c3po_config, device_config, flat_settings, with_settings
from c3po.train import C3POConfig, Trainer, goal_split, read_checkpoint_config
from chronogem import bridge, cpu_threads, distributed, envs, errors
from chronogem.dataset import load_goals
from chronogem.files import check_output_folder, holds_run, recover_run_folder, run_folder
from chronogem.metrics import EntropyConfig
from chronogem.agents import SACConfig
from chronogem.options import add_config_options, given_fields, parse_pairs
from chronogem.report import provenance


def _overrides(text: str) -> dict[str, Any] | None:
    return dict(parse_pairs(text, "--env-overrides")) if text else None


def _error(message: str) -> int:
    print(f"error: {errors.one_line(message)}", file=sys.stderr)
    return 2


def _check_out(args: argparse.Namespace, what: str) -> None:
    """--out before any work: a folder that can be written, holding no earlier run unless --overwrite (the
    run is staged beside it and moved in whole when complete: ``chronogem.files.run_folder``)."""
    check_output_folder(args.out)
    recover_run_folder(args.out)
    if holds_run(args.out) and not args.overwrite:
        raise FileExistsError(f"{args.out} already holds a {what}; pass --overwrite to replace it, or choose another "
                              "--out")


def cmd_train(args: argparse.Namespace) -> int:
    if args.env not in envs.NAMES:
        return _error(f"unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}")
    goals = load_goals(args.goals, env=args.env)  # the goal file, before anything is built or compiled
    # Under torchrun: join the process group before JAX or torch touch a device (it picks this process's GPU).
    dist = distributed.init()
    try:
        return _train(args, goals, dist)
    finally:
        if dist is not None:
            distributed.finish(dist)


def _train(args: argparse.Namespace, goals: Any, dist: Any) -> int:
    main = dist is None or dist.rank == 0
    say = print if main else (lambda *a, **k: None)
    given = {**given_fields(args, SACConfig), **given_fields(args, C3POConfig)}
    try:
        device = bridge.learner_device(args.device)
        base = read_checkpoint_config(args.out) if args.resume else device_config(device, args.env)
        config = with_settings(base, **given)
        trainer = Trainer(args.env, goals, args.out, config, resume=args.resume, overwrite=args.overwrite,
                          device=args.device,
                          env_overrides=_overrides(args.env_overrides), dist=dist)
    except errors.INPUT_ERRORS:
        if main:  # errors.run prints it; the other processes of a torchrun group stay silent
            raise
        return 2
    say(f"C3PO on {args.env}: {len(trainer.train_goals)} training goals, {config.num_envs} envs, "
        f"{config.total_env_steps} steps" + (f", resumed at {trainer.env_steps}" if args.resume else "")
        + (f" on {dist.world} processes" if dist is not None else ""), flush=True)
    errors.inputs_checked(args)
    cpu_threads.set_torch_cpu_threads(trainer.device)  # torch beside JAX on a CPU (chronogem.cpu_threads)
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


# EvalConfig's fields with options of their own: the episode's and the split's sizes default to the policies'
# training values, --seeds counts the seeds, --entropy-epochs sets the nested entropy config's.
_EVAL_OWN = ("episode_length", "seeds", "num_train_goals", "num_eval_goals", "split_seed", "entropy")


def cmd_evaluate(args: argparse.Namespace) -> int:
    if args.env not in envs.NAMES:
        return _error(f"unknown env {args.env!r}; valid names: {', '.join(envs.NAMES)}")
    if args.seeds < 1:
        return _error(f"--seeds must be >= 1, got {args.seeds}")
    # everything about the inputs, before anything is built or compiled
    check_output_folder(args.out)
    policies = _named(args.policies, "--policies")
    eval_sets = _named(args.eval_goals, "--eval-goals", compare_eval_sets)
    found = training_settings(policies)
    default = C3POConfig()
    entropy = EntropyConfig() if args.entropy_epochs is None else EntropyConfig(epochs=args.entropy_epochs)
    config = EvalConfig(
        episode_length=_from_training(args.episode_length, "episode_length", "--episode-length", found,
                                      default.episode_length),
        seeds=tuple(range(args.seeds)),
        num_train_goals=_from_training(args.num_train_goals, "num_train_goals", "--num-train-goals", found,
                                       default.num_train_goals),
        num_eval_goals=_from_training(args.num_eval_goals, "num_eval_goals", "--num-eval-goals", found,
                                      default.num_eval_goals),
        split_seed=_from_training(args.split_seed, "seed", "--split-seed", found, default.sac.seed),
        entropy=entropy, **given_fields(args, EvalConfig, skip=_EVAL_OWN))
    entropies = None
    if args.entropies:
        try:
            entropies = {k: float(v) for k, v in _named(args.entropies, "--entropies").items()}
        except ValueError as err:
            raise ValueError(f"--entropies: expected NAME=NATS,..., got {args.entropies!r} ({err})") from err
        bad = {k: v for k, v in entropies.items() if not math.isfinite(v)}
        if bad:
            raise ValueError(f"--entropies: every entropy must be a finite number of nats, got {bad}")
        unknown, missing = sorted(set(entropies) - set(eval_sets)), sorted(set(eval_sets) - set(entropies))
        if unknown or missing:
            raise ValueError(f"--entropies must name every evaluation set ({', '.join(eval_sets)}) and no "
                             f"other: unknown {unknown}, missing {missing}")
    inputs = prepare_inputs(args.env, policies, eval_sets, config)
    eps_grid(args.env, config.eps_min, config.eps_max, config.num_eps)  # a bad grid fails now, not after rollouts
    _check_out(args, "C3PO evaluation")
    print(f"C3PO evaluation on {args.env}: {len(policies)} policies x {len(eval_sets)} evaluation sets "
          f"({', '.join(f'{k} {len(v)}' for k, v in inputs.eval_goals.items())} goals), {args.seeds} seed(s), "
          f"{config.episode_length} steps", flush=True)
    errors.inputs_checked(args)
    results = run_cross_validation(inputs, config, entropies, device=args.device, log=print)
    runs = {k: v if os.path.isdir(v) else os.path.dirname(v) for k, v in policies.items()}
    runs = {k: v for k, v in runs.items() if os.path.isfile(os.path.join(v, "metrics.csv"))}
    used = {f"policy {k}": v for k, v in policies.items()} | {f"evaluation set {k}": v for k, v in eval_sets.items()}
    with run_folder(args.out, args.overwrite, "C3PO evaluation", provenance(used)) as folder:
        write_report(folder, results)
        if runs:  # policies given as run folders: their training curves side by side
            plot_training_curves(os.path.join(folder, "training_curves.png"), runs, f"C3PO training on {args.env}")
    print(report_table(results))
    print(f"wrote {args.out}")
    return 0


_NAMES = ", ".join(envs.NAMES)
_OVERWRITE_HELP = "replace the run in --out (its files are replaced all at once, when the new run is complete)"


def _train_parser(sub: Any) -> None:
    tr = sub.add_parser("train", help="train a goal-reaching policy; writes checkpoints, metrics and policy.pt")
    tr.add_argument("--env", required=True, help=f"environment, one of: {_NAMES}")
    tr.add_argument("--goals", required=True, help="goal dataset (.npz written by `chronogem explore` or a baseline)")
    tr.add_argument("--out", required=True, help="run folder: checkpoint.pt, policy.pt, metrics.csv, tensorboard/")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    tr.add_argument("--overwrite", action="store_true", help="start afresh in --out, removing the run there")
    tr.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    tr.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                    help="env overrides (default: those the goal set was generated with; must agree with them)")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_options(tr, C3POConfig, aliases={"total_env_steps": ["--steps"]}, skip=("sac",),
                       alternative=("without a GPU", CPU_DEFAULTS))
    add_config_options(tr, SACConfig, defaults=dataclasses.asdict(PAPER_SAC),
                       alternative=("without a GPU", CPU_DEFAULTS))
    tr.set_defaults(func=cmd_train)



def _evaluate_parser(sub: Any) -> None:
    ev = sub.add_parser("evaluate", help="cross-validate policies on evaluation goal sets: success-vs-eps curves, "
                        "AUC matrix, EWGA")
    ev.add_argument("--env", required=True, help=f"environment, one of: {_NAMES}")
    ev.add_argument("--policies", required=True, metavar="NAME=DIR,...",
                    help="C3PO run folders (or policy.pt files), each with a name")
    ev.add_argument("--eval-goals", required=True, metavar="NAME=FILE,...",
                    help="goal datasets to evaluate on, each with a name; a `chronogem compare` output folder "
                    "stands for all its goals/METHOD_seedS.npz")
    ev.add_argument("--out", required=True, help="report folder: table.md, success_curves.png, ewga.png, results.json")
    ev.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 of the reset distribution (default: 3)")
    ev.add_argument("--episode-length", type=int, default=None,
                    help="steps per episode (default: the policies' training episode length, else 128)")
    ev.add_argument("--num-train-goals", type=int, default=None,
                    help="the split's training size (default: the policies' training value, else 4096)")
    ev.add_argument("--num-eval-goals", type=int, default=None,
                    help="evaluation goals per file (default: the policies' training value, else 128)")
    ev.add_argument("--split-seed", type=int, default=None,
                    help="seed of the split (default: the policies' training seed, else 0)")
    ev.add_argument("--entropy-epochs", type=int, default=None, help="epochs of the entropy estimate's fit")
    ev.add_argument("--entropies", default="", metavar="NAME=NATS,...",
                    help="entropies of the evaluation sets, instead of estimating them")
    ev.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    ev.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    add_config_options(ev, EvalConfig, skip=_EVAL_OWN)
    ev.set_defaults(func=cmd_evaluate)



def _render_parser(sub: Any) -> None:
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
    rd.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    rd.set_defaults(func=cmd_render)


def _imitate_parser(sub: Any) -> None:
    p = sub.add_parser(
        "imitate", help="zero-shot imitation of a forward-reward expert (and of ChronoGEM trajectories)",
        description="The C3PO policy pursues every N-th state of an expert's demonstration in turn; writes the "
                    "paper's table (imitation.md, imitation.json), the demonstration, and videos.")
    p.add_argument("--env", required=True, help=f"body, one of: {', '.join(REWARDED)}")
    p.add_argument("--policy", required=True, action="append", metavar="DIR",
                   help="C3PO run folder or policy.pt; repeat for several policies (the paper: 3 ChronoGEM seeds)")
    expert = p.add_mutually_exclusive_group(required=True)
    expert.add_argument("--expert", metavar="DIR", help="folder holding expert.pt (e.g. OUT/expert of an earlier run)")
    expert.add_argument("--train-expert-steps", type=int, metavar="N",
                        help="train the expert with SAC for N transitions first (saved under OUT/expert)")
    p.add_argument("--expert-num-envs", type=int, default=ExpertConfig.num_envs,
                   help=f"parallel envs of the expert's SAC (default: {ExpertConfig.num_envs})")
    p.add_argument("--goals", default=None, metavar="FILE",
                   help="a ChronoGEM goal dataset saved with its ancestry: also imitate its trajectories")
    p.add_argument("--support", default="", metavar="NAME=FILE,...",
                   help="goal sets (the policies' training sets) to check the demonstration against: diagnostics.png")
    p.add_argument("--no-video", action="store_true", help="no videos")
    p.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while the expert trains")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    add_config_options(p, StudyConfig)
    p.set_defaults(func=cmd_imitate)


def _expert_parser(sub: Any) -> None:
    p = sub.add_parser("expert", help="train a forward-reward expert (SAC on gymnasium's reward) and show it moves",
                       description=expert_run.__doc__.split("\n\n")[1].replace("``", ""))
    p.add_argument("--env", required=True, help=f"body, one of: {', '.join(REWARDED)}")
    p.add_argument("--out", required=True, metavar="DIR", help="folder: expert.pt, history.csv, expert.json, ...")
    p.add_argument("--env-overrides", default="", metavar="NAME=VALUE,...",
                   help="the expert's env (e.g. action_scale=1.0: the body at gymnasium's strength; default: none)")
    p.add_argument("--max-seconds", type=float, default=None, help="stop training after this long (at a log)")
    p.add_argument("--log-every", type=int, default=None, help="env steps between logs and snapshots")
    p.add_argument("--demo-steps", type=int, default=DemoConfig.steps, help="steps of each demonstration")
    p.add_argument("--demo-seeds", type=int, default=DemoConfig.seeds, help="demonstrations (env seeds)")
    p.add_argument("--device", default=None, help="torch device (default: the GPU if JAX runs on one, else the CPU)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="remove the expert in --out first")
    add_config_options(p, ExpertConfig, aliases={"total_env_steps": ["--steps"]}, skip=("sac",))
    add_config_options(p, SACConfig, defaults=dataclasses.asdict(ExpertConfig.sac))
    p.set_defaults(func=cmd_expert)


def cmd_expert(args: argparse.Namespace) -> int:
    """`c3po expert`: ``c3po.expert_run.expert_command``. Returns the exit status."""
    _check_out(args, "forward-reward expert")
    print(summary_markdown(expert_command(args)), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = errors.Parser(prog="c3po", description="C3PO: goal-conditioned SAC on a goal dataset "
                           "with the success-threshold curriculum.")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_train_parser, _evaluate_parser, _imitate_parser, _render_parser, _expert_parser):
        add(sub)
    return parser


def cmd_render(args: argparse.Namespace) -> int:
    if args.env not in envs.BODY_NAMES:
        return _error(f"render needs a body, one of: {', '.join(envs.BODY_NAMES)}")
    if args.num_goals < 1:
        return _error(f"--num-goals must be >= 1, got {args.num_goals}")
    if args.steps is not None and args.steps < 1:
        return _error(f"--steps must be >= 1, got {args.steps}")
    check_output_folder(args.out)
    policy = load_policy(args.policy)
    if policy.meta["env"] != args.env:
        raise ValueError(f"{args.policy} is a policy for {policy.meta['env']!r}, not {args.env!r}")
    found = training_settings({"policy": args.policy})
    # the held-out goals of the policy's own training split (the run's sizes and seed, as it saved them)
    defaults = flat_settings(C3POConfig())
    trained = c3po_config(**{k: _from_training(None, k, "", found, defaults[k])
                             for k in ("num_train_goals", "num_eval_goals", "seed")})
    _, held_out, _ = goal_split(args.env, args.goals, trained)
    if "qpos" not in held_out.physics:
        raise ValueError(f"{args.goals} holds no qpos for its goals: cannot draw their poses")
    env = envs.make(args.env, **dict(policy.meta.get("env_overrides") or {}))
    k = min(args.num_goals, len(held_out))
    goals = {"obs": held_out.obs[:k].numpy(), "qpos": held_out.physics["qpos"][:k].numpy()}
    steps = _from_training(args.steps, "episode_length", "--steps", found, C3POConfig.episode_length)
    _check_out(args, "rendering")
    errors.inputs_checked(args)
    with run_folder(args.out, args.overwrite, "rendering",
                    provenance({"policy": args.policy, "goals": args.goals})) as folder:
        frames = policy_goal_frames(env, policy, goals, os.path.join(folder, "goal_frames.png"), steps=steps,
                                    seed=args.seed)
        print(f"goal_frames.png: {k} held-out goals, closest squared distances "
              + ", ".join(f"{d:.3g}" for d in frames["distance"]))
        if not args.no_video:
            path = policy_video(env, policy, goals, os.path.join(folder, "reaching.mp4"), seed=args.seed,
                                steps_per_goal=steps)
            print(f"wrote {os.path.join(args.out, os.path.basename(path))}")
    return 0


def _imitation_policies(args: argparse.Namespace, device: Any) -> tuple[list[tuple[str, Any]], dict[str, Any]]:
    """The --policy folders loaded, checked to be for --env and to share their env overrides."""
    policies, overrides = [], None
    for path in args.policy:
        policy = load_policy(path, device)
        if policy.meta.get("env") != args.env:
            raise ValueError(f"{path}: this policy is for env {policy.meta.get('env')!r}, not {args.env!r}")
        mine = dict(policy.meta.get("env_overrides") or {})
        if overrides is not None and mine != overrides:
            raise ValueError(f"{path}: env overrides {mine} differ from the first policy's {overrides}")
        overrides = mine
        policies.append((path, policy))
    return policies, overrides or {}


def _expert(args: argparse.Namespace, env: envs.Env, overrides: dict[str, Any], device: Any,
            config: ExpertConfig | None) -> Any:
    """--expert loaded and checked against the policies' env, or an expert trained with ``config`` for
    --train-expert-steps; the inputs count as checked once the expert is at hand or about to train."""
    if config is not None:
        errors.inputs_checked(args)
        return train_expert(env, config, out=os.path.join(args.out, "expert"), device=device,
                            progress=not args.no_progress, env_overrides=overrides).to(device)
    expert = load_expert(args.expert, device)
    theirs = dict(expert.meta.get("env_overrides") or {})
    differ = {k for k in set(theirs) | set(overrides) if theirs.get(k) != overrides.get(k)}
    if expert.meta.get("env") != args.env or differ - EXPERT_MAY_DIFFER:
        raise ValueError(f"{args.expert}: the expert is for {expert.meta.get('env')!r} with overrides {theirs}, the "
                         f"policies for {args.env!r} with {overrides} (only {', '.join(EXPERT_MAY_DIFFER)} may differ)")
    errors.inputs_checked(args)
    return expert


def cmd_imitate(args: argparse.Namespace) -> int:
    """`c3po imitate`: see its parser. Returns the exit status."""
    if args.env not in REWARDED:
        return _error(f"no forward reward for env {args.env!r}; supported: {', '.join(REWARDED)}")
    # Everything about the inputs before anything is trained or compiled (a ValueError: `error:` and exit 2).
    args.study = StudyConfig(**given_fields(args, StudyConfig))
    device = bridge.learner_device(args.device)
    config = None if args.expert is not None else ExpertConfig(total_env_steps=args.train_expert_steps,
                                                               num_envs=args.expert_num_envs)
    goals = None
    if args.goals is not None:
        goals = load_goals(args.goals, env=args.env, with_ancestry=True)
        if goals.ancestry is None:
            return _error(f"{args.goals}: saved without its ancestry, so its trajectories cannot be rebuilt")
    policies, overrides = _imitation_policies(args, device)
    args.support_sets = {name: load_goals(str(file), env=args.env).obs for name, file in parse_pairs(args.support,
                                                                                                   "--support")}
    _check_out(args, "C3PO imitation")
    named = {f"policy {i}": p for i, p in enumerate(args.policy)} | ({"expert": args.expert} if args.expert else {})
    named |= ({"goals": args.goals} if args.goals else {}) | {f"support {n}": f for n, f in parse_pairs(args.support)}
    with run_folder(args.out, args.overwrite, "C3PO imitation", provenance(named)) as folder:
        status = _imitate_into(folder, args, device, config, goals, policies, overrides)
    print(f"wrote {args.out}")
    return status


def _imitate_into(folder: str, args: argparse.Namespace, device: Any, config: ExpertConfig | None, goals: Any,
                  policies: list[tuple[str, Any]], overrides: dict[str, Any]) -> int:
    """`c3po imitate`'s work (``c3po.imitation.imitation_study``), written into the staging ``folder`` (moved
    to --out when complete); the files the report names are named where they will be, under --out."""
    env = envs.make(args.env, **overrides)
    expert = _expert(argparse.Namespace(**{**vars(args), "out": folder}), env, overrides, device, config)
    study = args.study
    extra = {"device": str(jax.devices()[0].device_kind), "expert_env_steps": expert.meta.get("total_env_steps"),
             "env_overrides": overrides}
    expert_overrides = dict(expert.meta.get("env_overrides") or {})
    extra["expert_env_overrides"] = expert_overrides
    expert_env = envs.make(args.env, **expert_overrides) if expert_overrides != overrides else None
    row = imitation_study(folder, env, policies, expert, study, extra, goals=goals, expert_env=expert_env,
                          video=None if args.no_video else render_video, shown_as=args.out, support=args.support_sets)
    print(table_markdown([row]), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command's exit status: 0, 130 for an interrupted training, or 2 for a bad input (one ``error:``
    line, ``chronogem.errors``)."""
    args = build_parser().parse_args(argv)
    chronogem.enable_compilation_cache()  # MJX compiles once per machine, not once per run
    return errors.run(args.func, args)


if __name__ == "__main__":
    sys.exit(main())
