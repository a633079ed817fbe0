"""C3PO's training iteration on a CPU, broken down: the env step, the policy's collection, the updates and
the whole iteration, for several settings side by side in one run, with the device.

    python benchmarks/c3po_cpu_speed.py --out benchmarks/results/c3po_cpu_speed       # the default variants
    python benchmarks/c3po_cpu_speed.py --variants "envs=512,jax=2,torch=1,ups=4" --iters 10 --out /tmp/s

A variant is a comma-separated list of settings (the rest from ``BASE``): ``env`` (hopper, walker2d, ant, maze:
the maze with its own C3PO settings, ``envs.spec("maze").c3po``, under the variant's),
``engine`` (the bodies' engine: auto, mjx, mujoco), ``engine_threads`` (MuJoCo C's threads; 0: one per
CPU), ``envs`` (num_envs), ``hidden``
(widths, ``256x256``), ``batch``, ``ups`` (updates per vectorised step), ``jax`` (JAX CPU devices the envs
are sharded over: ``XLA_FLAGS=--xla_force_host_platform_device_count``, so each variant runs in a fresh
process), ``precision`` (the updates' arithmetic: tf32, float32 on a CPU, or bf16 autocast), ``emitters``
(XLA's CPU fusion emitters: ``off``, the package's default, or ``on``, XLA's own default) and ``torch``
(torch's CPU threads; ``default`` leaves torch's own). Each process, after its own warm-up (compilation
never counts), synchronising with ``jax.block_until_ready``, times:

1. env step: the collector's jitted task step alone (physics, observation, finiteness) on fixed actions;
2. collect: ``Collector.collect`` with the learner's policy acting (env step, the policy's forward pass,
   the hand-overs between JAX and torch, rewards, the reset of finished envs);
3. updates: the iteration's updates alone (``Loop.run_updates``, replay sampling included);
4. iteration: the whole ``Trainer.step`` (collect with the updates queued while JAX steps, curriculum,
   normaliser, replay). ``rest`` is the iteration minus collect and updates: negative where the env step
   and the updates overlap (JAX steps on its own threads while torch updates).

With ``--repeats R`` the variants run R times, interleaved (A, B, A, B, ...), so that a noisy machine's
slow spells fall on every variant alike; the report adds each variant's median over its repeats and its
ratio to the first variant's. Writes OUT/c3po_cpu_speed.json, .md and .png (env steps per second of every
variant's iteration, the medians where repeated).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# A goal set per body (what the goals are does not change the speed): hopper's random walk, ChronoGEM's others.
GOALS = {name: os.path.join(ROOT, "benchmarks", "results", file) for name, file in (
    ("hopper", "random_walk_hopper_goals.npz"), ("walker2d", "explore_scale_walker2d_gpu_default_goals.npz"),
    ("ant", "explore_scale_ant_gpu_tempered_goals.npz"), ("maze", "c3po_cpu/maze_explore/goals.npz"))}
BASE = {"env": "hopper", "envs": "128", "hidden": "256x256", "batch": "256", "ups": "1", "jax": "1",
        "emitters": "off", "torch": "default", "engine": "auto", "engine_threads": "0", "precision": "tf32"}
DEFAULT_VARIANTS = [
    "envs=128,ups=1,jax=1,torch=default",  # `c3po train` at these sizes with torch's and JAX's own threads
    "envs=128,ups=1,jax=1,torch=1",
    "envs=512,ups=4,jax=1,torch=1",
    "envs=512,ups=8,jax=1,torch=1",  # JAX on one core, torch on the other
    "envs=512,ups=2,jax=2,torch=1",
    "envs=512,ups=4,jax=2,torch=1",  # the envs sharded over both cores
    "envs=512,ups=16,jax=2,torch=1",  # the paper's ratio, 32 updates per 1024 transitions
    "envs=1024,ups=8,jax=2,torch=1",
    "envs=512,ups=8,hidden=128x128,jax=2,torch=1",
    "envs=512,ups=4,jax=2,torch=1,emitters=on",  # XLA's own code generator, against the recipe's row above
    "envs=1024,ups=8,jax=2,torch=1,emitters=on",
]


def parse_variant(text: str) -> dict[str, str]:
    """A variant's settings, BASE's where not given; unknown names are an error."""
    given = dict(item.split("=", 1) for item in filter(None, text.split(",")))
    unknown = sorted(set(given) - set(BASE))
    if unknown:
        raise SystemExit(f"unknown variant setting(s) {unknown}; known: {sorted(BASE)}")
    if given.get("env", BASE["env"]) not in GOALS:
        raise SystemExit(f"env must be one of {sorted(GOALS)}, got {given['env']!r}")
    return {**BASE, **given}


def _block(x: Any) -> None:
    import jax

    jax.block_until_ready(x)


def _per_call(fn: Any, iters: int, sync: Any) -> float:
    """Seconds per call of ``fn`` over ``iters`` calls, synchronised before and after."""
    sync()
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    sync()
    return (time.perf_counter() - t0) / iters


def worker(v: dict[str, str], iters: int) -> dict[str, Any]:
    """One variant, measured in this process (see the module docstring)."""
    import jax
    import torch

    import c3po  # noqa: F401  (chronogem first: JAX's settings)
    from chronogem.report import device_name
    from c3po.config import c3po_config
    from chronogem import envs
    from c3po.train import Trainer

    if v["torch"] != "default":
        torch.set_num_threads(int(v["torch"]))
    envs_, ups = int(v["envs"]), float(v["ups"])
    hidden = tuple(int(w) for w in v["hidden"].split("x"))
    given = dict(precision=v["precision"], num_envs=envs_, batch_size=int(v["batch"]), hidden=hidden, lr=3e-4,
                 updates_per_step=ups, learning_starts=4 * envs_, buffer_size=2**17, num_train_goals=1024,
                 num_eval_goals=128, total_env_steps=2**62, eval_every=0, log_every=2**62, checkpoint_every=0,
                 checkpoint_replay=False, tensorboard=False)
    config = c3po_config(**{**dict(envs.spec(v["env"]).c3po), **given})
    overrides = ({} if v["engine"] == "auto" else {"engine": v["engine"]}) | (
        {"engine_threads": int(v["engine_threads"])} if int(v["engine_threads"]) else {})
    trainer = Trainer(v["env"], GOALS[v["env"]], tempfile.mkdtemp(prefix="c3po_cpu_speed_"), config,
                      env_overrides=overrides)
    collector, loop = trainer.collector, trainer.loop
    sync = lambda: _block(collector.state)  # noqa: E731
    out: dict[str, Any] = {**v, "engine": trainer.env.engine, "device": device_name(), "jax_devices": len(jax.devices()),
                           "torch_threads": torch.get_num_threads(), "sharded": len(collector.placement.device_set),
                           "torch_version": torch.__version__, "jax_version": jax.__version__,
                           "xla_flags": os.environ.get("XLA_FLAGS", "")}

    action = jax.device_put(jax.numpy.zeros((envs_, collector.task.action_dim)), collector.placement)
    step = lambda: collector._step_fn(collector.state, action)  # noqa: E731  (the jitted step alone)
    _block(step())
    out["env_step_ms"] = 1e3 * _per_call(lambda: _block(step()), iters, sync)

    while not loop.learning():  # fill the replay to the first update (random actions, no updates)
        trainer.step()
    for _ in range(3):  # warm-up with updates
        trainer.step()
    out["collect_ms"] = 1e3 * _per_call(lambda: collector.collect(trainer.policy), iters, sync)
    block = max(1, int(ups))
    out["updates_ms"] = 1e3 * _per_call(lambda: loop.run_updates(block), iters, sync)
    out["ms_per_update"] = out["updates_ms"] / block
    steps0, updates0 = trainer.env_steps, trainer.updates
    dt = _per_call(trainer.step, iters, sync)
    out["iteration_ms"] = 1e3 * dt
    out["rest_ms"] = out["iteration_ms"] - out["collect_ms"] - out["updates_ms"] * ups / block
    out["env_steps_per_s"] = (trainer.env_steps - steps0) / (dt * iters)
    out["updates_per_s"] = (trainer.updates - updates0) / (dt * iters)
    out["env_only_steps_per_s"] = envs_ / (out["env_step_ms"] / 1e3)
    out["loss_finite"] = bool(all(torch.isfinite(x).item() for x in loop.losses.values()))
    return out


def _run(text: str, args: argparse.Namespace, repeat: int = 0) -> dict[str, Any]:
    v = parse_variant(text)
    path = os.path.join(args.out, "parts", text.replace(",", "_").replace("=", "") + f"_r{repeat}.json")
    if v["emitters"] not in ("on", "off"):
        raise SystemExit(f"emitters must be on or off, got {v['emitters']!r}")
    ours = ("host_platform_device_count", "xla_cpu_use_fusion_emitters")
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if not any(o in f for o in ours))
    flags += (f" --xla_force_host_platform_device_count={v['jax']}"
              f" --xla_cpu_use_fusion_emitters={'true' if v['emitters'] == 'on' else 'false'}")
    env = {**os.environ, "XLA_FLAGS": flags.strip()}
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", text, "--json", path, "--iters", str(args.iters)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=args.variant_timeout)
    except subprocess.TimeoutExpired:  # a row that says so (MJX's sharded ant compiled for over 300 s here)
        return {**v, "variant": text, "repeat": repeat, "error": f"no result within {args.variant_timeout:.0f} s"}
    if proc.returncode or not os.path.exists(path):
        tail = (proc.stdout + proc.stderr).strip().splitlines()
        return {**v, "variant": text, "repeat": repeat, "error": (tail[-1] if tail else "")[:500]}
    result = {**json.load(open(path)), "variant": text, "repeat": repeat, "process_s": time.perf_counter() - t0}
    print(f"{text}: {result['env_steps_per_s']:.0f} env steps/s, {result['updates_per_s']:.1f} updates/s "
          f"(env step {result['env_step_ms']:.0f} ms, collect {result['collect_ms']:.0f}, updates "
          f"{result['updates_ms']:.0f}, iteration {result['iteration_ms']:.0f})", flush=True)
    return result


def medians(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per variant (in first-seen order): its repeats that ran, the median env steps/s and ms per update over
    them, and the median's ratio to the first variant's (None where a variant has no run)."""
    import statistics

    order = list(dict.fromkeys(r["variant"] for r in rows))
    out = []
    for text in order:
        done = [r for r in rows if r["variant"] == text and r.get("env_steps_per_s")]
        out.append({"variant": text, "runs": len(done),
                    "env_steps_per_s": statistics.median(r["env_steps_per_s"] for r in done) if done else None,
                    "ms_per_update": statistics.median(r["ms_per_update"] for r in done) if done else None})
    base = out[0]["env_steps_per_s"] if out else None
    for m in out:
        m["ratio"] = m["env_steps_per_s"] / base if base and m["env_steps_per_s"] else None
    return out


def _report(rows: list[dict[str, Any]], out: str, load: tuple[tuple[float, ...], tuple[float, ...]]) -> None:
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import markdown_table
    from chronogem.plots import bar_chart

    devices = sorted({r["device"] for r in rows if r.get("device")})
    summary = medians(rows)
    repeated = any(m["runs"] > 1 for m in summary)
    write_json(os.path.join(out, "c3po_cpu_speed.json"), {"devices": devices, "rows": rows, "medians": summary,
                                                          "load_before": load[0], "load_after": load[1]},
               sort_keys=True)
    keys = ["env", "engine", "envs", "hidden", "batch", "ups", "precision", "emitters", "sharded", "torch_threads",
            "repeat", "env_steps_per_s", "updates_per_s", "iteration_ms", "env_step_ms", "collect_ms", "updates_ms",
            "ms_per_update", "rest_ms", "env_only_steps_per_s", "error"]
    header = ["env", "engine", "envs", "hidden", "batch", "updates / step", "precision", "fusion emitters",
              "JAX devices", "torch threads", "repeat", "iteration: env steps/s", "iteration: updates/s",
              "ms / iteration", "env step ms", "collect ms", "updates ms", "ms / update", "rest ms",
              "env step alone: env steps/s", "error"]
    md = [f"# C3PO training iteration on the CPU: {', '.join(devices) or 'no device'}, {time.strftime('%Y-%m-%d')}\n",
          f"One process per row; `rest` is the iteration minus collect and updates (negative where "
          f"the env step and the updates overlap). Load average (1, 5, 15 min) before {load[0]}, after "
          f"{load[1]}.\n",
          markdown_table(header, [[r.get(k, "") if r.get(k) is not None else "" for k in keys] for r in rows])]
    if repeated:
        md += ["\n## Medians over the repeats (interleaved), and their ratio to the first variant's\n",
               markdown_table(["variant", "runs", "env steps/s (median)", "ms / update (median)", "ratio"],
                              [[m["variant"], m["runs"], m["env_steps_per_s"], m["ms_per_update"], m["ratio"]]
                               for m in summary])]
    write_atomic(os.path.join(out, "c3po_cpu_speed.md"), "\n".join(md))
    done = [m for m in summary if m["env_steps_per_s"]]
    if done:
        bar_chart(os.path.join(out, "c3po_cpu_speed.png"), [m["variant"].replace(",", "\n") for m in done],
                  [m["env_steps_per_s"] for m in done],
                  ylabel="env steps / s (full iteration" + (", median)" if repeated else ")"),
                  title=f"C3PO iteration, {', '.join(devices)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, help="variants (module docstring)")
    p.add_argument("--out", default="benchmarks/results/c3po_cpu_speed", help="results folder")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per measurement")
    p.add_argument("--repeats", type=int, default=1, help="runs of every variant, interleaved (>= 1)")
    p.add_argument("--variant-timeout", type=float, default=1800.0, help="seconds a variant's process may take")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--json", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        from chronogem.files import write_json

        write_json(args.json, worker(parse_variant(args.worker), args.iters), sort_keys=True)
        return
    if args.repeats < 1:
        raise SystemExit(f"--repeats must be >= 1, got {args.repeats}")
    for text in args.variants:
        parse_variant(text)  # a bad variant fails before the first one runs
    os.makedirs(os.path.join(args.out, "parts"), exist_ok=True)
    before, rows = os.getloadavg(), []
    for repeat in range(args.repeats):
        for text in args.variants:
            rows.append(_run(text, args, repeat))
            if "error" in rows[-1]:
                print(f"{text}: FAILED {rows[-1]['error']}", flush=True)
            _report(rows, args.out, (before, os.getloadavg()))  # after every run: a cut benchmark keeps its rows
    print(open(os.path.join(args.out, "c3po_cpu_speed.md")).read())


if __name__ == "__main__":
    main()
