"""`c3po expert`: a forward-reward expert trained (``c3po.expert.train_expert``) and shown to do its task.

A run folder holds ``expert.pt`` and ``history.csv``, both rewritten at every log while the expert trains
(so a run stopped by a time limit, Ctrl-C or SIGTERM keeps what it learnt), then the expert's deterministic
demonstrations, one per env seed (``demonstration_seedS.npz``, a ``c3po.pursuit.Trajectory``), and
``expert.json``: per seed the return under gymnasium's reward, how far the root advanced in x, how many
steps were healthy, and the torso's height. An expert that stands still earns the healthy reward alone and
advances by about nothing; the advance is what tells an expert that does its task. ``expert.png`` draws
the training returns and each demonstration's root x and height against time.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import os
import shutil
import time
from typing import Any, Sequence

import mujoco
import numpy as np
import torch

from c3po.expert import EXPERT_FILE, REWARDED, ExpertConfig, forward_reward, save_expert, train_expert
from c3po.pursuit import Trajectory, expert_trajectory
from chronogem import bridge, envs, errors, validate
from chronogem.agents import PolicyNet, SACConfig
from chronogem.options import given_fields, parse_pairs
from chronogem.envs import Env
from chronogem.files import atomic_write, save_png, write_json, write_text
from chronogem.interrupt import deferred_interrupt
from chronogem.report import markdown_table

SUMMARY_FILE = "expert.json"
HISTORY_FILE = "history.csv"


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The expert's demonstrations, as the imitation study uses them."""

    steps: int = 300
    """Steps of each demonstration (the paper's zero-shot table: 300; >= 1)."""

    seeds: int = 3
    """Env seeds, one demonstration each (seed s starts from ``env.reset(jax.random.key(s), 1)``; >= 1)."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "steps", "seeds")


def demonstration_summary(env: Env, demo: Trajectory) -> dict[str, float]:
    """What one demonstration shows: its return, the root's advance in x (m), the healthy steps (gymnasium's
    test on each state after a step) and the root's height (``height_index``)."""
    reward = forward_reward(env)
    qpos, qvel = torch.as_tensor(demo.qpos), torch.as_tensor(demo.qvel)
    healthy = reward.healthy(qpos[1:], qvel[1:])
    z = demo.qpos[:, height_index(env)]
    return {"return": demo.ret, "x_advance": float(demo.qpos[-1, 0] - demo.qpos[0, 0]),
            "max_x": float(demo.qpos[:, 0].max() - demo.qpos[0, 0]), "healthy_steps": int(healthy.sum()),
            "steps": len(demo), "height_mean": float(z.mean()), "height_min": float(z.min())}


MIN_ADVANCE = 1.0
"""Metres the root must advance in x over a demonstration for an expert to count as doing its task
(``moves``): a standing hopper advances by about a millimetre in 300 steps."""

MIN_HEALTHY_SHARE = 0.95
"""The share of a demonstration's steps that must be healthy (``moves``): a body that falls forward
advances too, but stays unhealthy from its fall on; a walker that stumbles for a step and goes on does not."""


def moves(row: dict[str, float], min_advance: float = MIN_ADVANCE) -> bool:
    """Whether a ``demonstration_summary`` shows an expert doing its task: the root ``min_advance`` metres
    further forward at the end, and at least ``MIN_HEALTHY_SHARE`` of the steps healthy."""
    return row["healthy_steps"] >= MIN_HEALTHY_SHARE * row["steps"] and row["x_advance"] >= min_advance


def height_index(env: Env) -> int:
    """The qpos entry of the root's height, read from the model: 2 where the root joint is free (x, y, z,
    quaternion...: ant, humanoid), 1 for the planar bodies (x, z, angle...)."""
    return 2 if int(env.mj_model.jnt_type[0]) == int(mujoco.mjtJoint.mjJNT_FREE) else 1


def demonstrations(expert: PolicyNet, env: Env, config: DemoConfig) -> list[Trajectory]:
    """The expert's deterministic demonstration from the start of each env seed 0 .. config.seeds - 1."""
    return [expert_trajectory(expert, env, config.steps, seed=s) for s in range(config.seeds)]


def summarise(env: Env, demos: Sequence[Trajectory]) -> dict[str, Any]:
    """Per-seed ``demonstration_summary`` and their means."""
    rows = [demonstration_summary(env, d) for d in demos]
    return {"per_seed": rows, "moves": all(moves(r) for r in rows), "min_advance": MIN_ADVANCE,
            "min_healthy_share": MIN_HEALTHY_SHARE,
            **{f"mean_{k}": float(np.mean([r[k] for r in rows])) for k in ("return", "x_advance", "healthy_steps")}}


def history_csv(history: Sequence[dict[str, float]]) -> str:
    """The training log as CSV text, one row a log record (the union of their keys as columns)."""
    keys: list[str] = []
    for record in history:
        keys += [k for k in record if k not in keys]
    text = io.StringIO()
    writer = csv.DictWriter(text, keys, restval="")
    writer.writeheader()
    writer.writerows(history)
    return text.getvalue()


def plot_expert(path: str, env: Env, history: Sequence[dict[str, float]], demos: Sequence[Trajectory]) -> None:
    """``expert.png``: the mean training return against env steps; each demonstration's root x and height
    against its steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    steps = [r["env_steps"] for r in history]
    axes[0].plot(steps, [r.get("episode_return", math.nan) for r in history], marker=".")
    axes[0].set(xlabel="env steps", ylabel="mean episode return", title=f"{env.name}: the expert's training")
    for s, demo in enumerate(demos):
        axes[1].plot(demo.qpos[:, 0] - demo.qpos[0, 0], label=f"seed {s}")
        axes[2].plot(demo.qpos[:, height_index(env)], label=f"seed {s}")
    axes[1].set(xlabel="step", ylabel="root x advance (m)", title="demonstrations: forward progress")
    axes[2].set(xlabel="step", ylabel="root height (m)", title="demonstrations: height")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    save_png(path, fig)
    plt.close(fig)


def run_expert(out: str, env: Env, config: ExpertConfig, demo: DemoConfig = DemoConfig(),
               device: torch.device | str | None = None, max_seconds: float | None = None,
               log_every: int | None = None, progress: bool = True,
               env_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train an expert into the folder ``out`` (see the module docstring) for ``config.total_env_steps``
    transitions or until ``max_seconds`` of training have passed or Ctrl-C / SIGTERM arrives (checked at
    each log), then demonstrate it and write the summary, which is returned. ``env_overrides``: those
    ``env`` was made with, recorded with the expert (e.g. ``action_scale=1.0``: the body at full strength)."""
    os.makedirs(out, exist_ok=True)
    start = time.perf_counter()

    with deferred_interrupt() as interrupted:
        def on_log(record: dict[str, float], snapshot: PolicyNet) -> bool:
            save_expert(out, snapshot)
            write_text(os.path.join(out, HISTORY_FILE), history_csv(snapshot.meta["history"]))
            return interrupted() or (max_seconds is not None and time.perf_counter() - start > max_seconds)

        expert = train_expert(env, config, device=device, progress=progress, log_every=log_every, on_log=on_log,
                              env_overrides=env_overrides)
    save_expert(out, expert)
    demos = demonstrations(expert, env, demo)
    for s, d in enumerate(demos):
        atomic_write(os.path.join(out, f"demonstration_seed{s}.npz"),
                     lambda tmp, d=d: np.savez(tmp, **dataclasses.asdict(d)), ".npz")
    summary = {"env": env.name, "env_overrides": expert.meta.get("env_overrides"), "expert": EXPERT_FILE,
               "env_steps": expert.meta.get("total_env_steps"), "train_seconds": time.perf_counter() - start,
               "device": str(device), "demo_steps": demo.steps, **summarise(env, demos),
               "config": dataclasses.asdict(config)}
    write_json(os.path.join(out, SUMMARY_FILE), summary, default=str)
    plot_expert(os.path.join(out, "expert.png"), env, expert.meta["history"], demos)
    return summary


def summary_markdown(summary: dict[str, Any]) -> str:
    """The per-seed table of an ``expert.json``."""
    rows = [[s, f"{r['return']:.1f}", f"{r['x_advance']:.3f}", f"{r['healthy_steps']} / {r['steps']}",
             f"{r['height_mean']:.3f}"] for s, r in enumerate(summary["per_seed"])]
    return (f"{summary['env']} expert, {summary['env_steps']} env steps: {summary['demo_steps']}-step "
            "demonstrations\n\n" + markdown_table(["env seed", "return", "root x advance (m)", "healthy steps",
                                                    "mean height (m)"], rows))


def expert_command(args: argparse.Namespace) -> dict[str, Any]:
    """`c3po expert`'s work from its parsed options (``c3po.cli``): every input checked (a ValueError names
    the bad one) before ``run_expert`` trains into ``args.out``; returns the summary."""
    if args.env not in REWARDED:
        raise ValueError(f"no forward reward for env {args.env!r}; supported: {', '.join(REWARDED)}")
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise ValueError(f"--max-seconds must be > 0, got {args.max_seconds}")
    if args.log_every is not None and args.log_every < 1:
        raise ValueError(f"--log-every must be >= 1, got {args.log_every}")
    sac = dataclasses.replace(ExpertConfig.sac, **given_fields(args, SACConfig))
    config = ExpertConfig(**{**given_fields(args, ExpertConfig), "sac": sac})
    demo = DemoConfig(args.demo_steps, args.demo_seeds)
    overrides = dict(parse_pairs(args.env_overrides, "--env-overrides")) if args.env_overrides else {}
    env = envs.make(args.env, **overrides)
    device = bridge.learner_device(args.device)
    errors.inputs_checked(args)
    if args.overwrite and os.path.isdir(args.out):
        shutil.rmtree(args.out)
    return run_expert(args.out, env, config, demo, device, args.max_seconds, args.log_every, not args.no_progress,
                      overrides)
