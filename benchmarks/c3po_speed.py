"""C3PO speed at the paper's sizes, side by side in one run: the SAC update eager vs compiled, the collector
alone, and the whole training loop, with the device name.

    python benchmarks/c3po_speed.py --out benchmarks/results                 # GPU: hopper, 1024 actors, 4 x 1024
    python benchmarks/c3po_speed.py --goals runs/hopper/goals.npz --out ...  # on a ChronoGEM goal set
    python benchmarks/c3po_speed.py --small --out /tmp/c3po_speed            # CPU smoke test, tiny sizes

Without ``--goals`` the goals are random-walk final states (chronogem.baselines.random_walk_goals, horizon
128): the speed does not depend on which goals are pursued. Measured, each after its own warm-up (compilation
never counts), synchronising with ``torch.cuda.synchronize`` and ``jax.block_until_ready``:

1. the SAC update on batches from a filled replay buffer: eager, ``torch.compile`` (default mode),
   ``torch.compile(mode="reduce-overhead")`` (CUDA graphs between the optimiser steps' graph breaks) and the
   whole update captured by hand in one CUDA graph, of eager or of compiled kernels (``SAC.graphed_update``),
   each in full float32 and with TF32 matmuls (``--precisions``); a variant that fails is recorded with its
   error;
2. the collector alone (uniform random actions, then the policy acting): env steps per second;
3. the full C3PO iteration (collect, curriculum, store, ``updates_per_step`` updates) with each update
   variant that worked: env steps and updates per second;
4. whether the loop waits on the host: a few steady-state iterations under
   ``torch.cuda.set_sync_debug_mode("error")`` (any torch host synchronisation raises) and
   ``jax.transfer_guard("disallow")`` (any implicit host <-> device transfer in JAX raises).

Writes ``OUT/c3po_speed_TAG.json`` and ``.md`` (TAG: gpu or cpu, or ``--tag``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
import traceback
from typing import Any, Callable

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# Names of torch.set_float32_matmul_precision's settings (they only matter on a GPU).
PRECISIONS = {"fp32": "highest", "tf32": "high"}


def _sync(device: Any) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_updates(update: Callable, sample: Callable, device: Any, warmup: int, iters: int) -> dict[str, float]:
    """Seconds of the first call (compilation), then updates per second over ``iters`` after ``warmup``."""
    t0 = time.perf_counter()
    update(sample())
    _sync(device)
    first = time.perf_counter() - t0
    for _ in range(warmup):
        update(sample())
    _sync(device)
    batches = [sample() for _ in range(iters)]  # sampling is timed separately, in the loop measurement
    _sync(device)
    t0 = time.perf_counter()
    for b in batches:
        out = update(b)
    _sync(device)
    dt = time.perf_counter() - t0
    return {"first_call_s": first, "updates_per_s": iters / dt, "ms_per_update": 1e3 * dt / iters,
            "critic_loss": float(out["critic_loss"])}


def _time_collect(trainer: Any, policy: Callable, warmup: int, iters: int) -> dict[str, float]:
    import jax

    collector = trainer.collector
    for _ in range(warmup):
        collector.collect(policy)
    jax.block_until_ready(collector.state)
    _sync(trainer.device)
    t0 = time.perf_counter()
    for _ in range(iters):
        collector.collect(policy)
    jax.block_until_ready(collector.state)
    _sync(trainer.device)
    dt = time.perf_counter() - t0
    return {"env_steps_per_s": collector.num_envs * iters / dt, "ms_per_step": 1e3 * dt / iters}


def _time_loop(trainer: Any, warmup: int, iters: int) -> dict[str, float]:
    import jax

    for _ in range(warmup):
        trainer.step()
    jax.block_until_ready(trainer.collector.state)
    _sync(trainer.device)
    steps0, updates0 = trainer.env_steps, trainer.updates
    t0 = time.perf_counter()
    for _ in range(iters):
        trainer.step()
    jax.block_until_ready(trainer.collector.state)
    _sync(trainer.device)
    dt = time.perf_counter() - t0
    return {"env_steps_per_s": (trainer.env_steps - steps0) / dt, "updates_per_s": (trainer.updates - updates0) / dt,
            "ms_per_iteration": 1e3 * dt / iters}


def _host_wait_check(trainer: Any, iters: int) -> dict[str, str]:
    """Run ``iters`` iterations with torch's sync debug mode at "error" and JAX's transfer guard at
    "disallow"; report "none" or the error each raised."""
    import jax
    import torch

    out = {}
    if trainer.device.type == "cuda":
        torch.cuda.set_sync_debug_mode("error")
        try:
            for _ in range(iters):
                trainer.step()
            _sync(trainer.device)
            out["torch_host_sync"] = "none"
        except Exception as err:  # the first synchronising op raises; record which
            out["torch_host_sync"] = f"{type(err).__name__}: {str(err).splitlines()[0][:300]}"
        finally:
            torch.cuda.set_sync_debug_mode("default")
    else:
        out["torch_host_sync"] = "not applicable (CPU)"
    try:
        with jax.transfer_guard("disallow"):
            for _ in range(iters):
                trainer.step()
        out["jax_implicit_transfer"] = "none"
    except Exception as err:
        out["jax_implicit_transfer"] = f"{type(err).__name__}: {str(err).splitlines()[0][:300]}"
    return out


def _goal_set(env_name: str, env: Any, path: str | None, num: int, seed: int) -> Any:
    import torch

    from chronogem.baselines import RandomWalkConfig, random_walk_goals
    from chronogem.dataset import GoalSet, load_goals

    if path:
        return load_goals(path, env=env_name)
    state, info = random_walk_goals(env, RandomWalkConfig(num_states=num, horizon=128, seed=seed))
    import numpy as np

    return GoalSet(torch.as_tensor(np.array(state.obs)), {}, {"env": env_name, "method": "random_walk", **info})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper", help="a registered env (default hopper)")
    p.add_argument("--goals", default=None, help="goal dataset for --env (default: random-walk final states)")
    p.add_argument("--out", default="benchmarks/results", help="folder of the JSON and markdown results")
    p.add_argument("--tag", default=None, help="file name tag (default: gpu or cpu)")
    p.add_argument("--small", action="store_true", help="tiny sizes for a CPU smoke test")
    p.add_argument("--modes", nargs="+", default=["cuda-graph", "eager", "default", "reduce-overhead"],
                   help="update variants, measured in this order on one learner: eager, torch.compile modes, the "
                        "update captured whole in one CUDA graph (cuda-graph: eager kernels, cuda-graph-compiled: "
                        "compiled ones; GPU only). A hand capture goes first: once the learner has stepped on the "
                        "default stream, capturing it may fail (measured on torch 2.11), and a failed capture "
                        "leaves the CUDA RNG unusable for the variants after it")
    p.add_argument("--update-iters", type=int, default=None, help="timed updates per variant")
    p.add_argument("--collect-iters", type=int, default=None, help="timed collector steps")
    p.add_argument("--precisions", nargs="+", choices=sorted(PRECISIONS), default=["fp32", "tf32"],
                   help="float32 matmul precisions to measure, the first is the reference (default: fp32 tf32)")
    p.add_argument("--loop-iters", type=int, default=None, help="timed training iterations per variant")
    args = p.parse_args()

    import jax
    import torch

    import c3po  # noqa: F401  (imports chronogem first: JAX's memory setting)
    from benchmarks.common import device_name, markdown_table, write_atomic, write_json
    from c3po.train import C3POConfig, Trainer, compiled_update
    from chronogem import envs
    from chronogem.agents import uniform_policy

    paper = C3POConfig()
    if args.small:
        config = dataclasses.replace(paper, num_envs=16, batch_size=64, hidden=(32, 32), learning_starts=64,
                                     buffer_size=4096, updates_per_step=2.0, num_train_goals=64, num_eval_goals=8)
        iters = dict(update=20, collect=10, loop=5, warmup=5)
    else:
        config = paper
        iters = dict(update=100, collect=100, loop=10, warmup=5)
    iters["update"] = args.update_iters or iters["update"]
    iters["collect"] = args.collect_iters or iters["collect"]
    iters["loop"] = args.loop_iters or iters["loop"]
    config = dataclasses.replace(config, total_env_steps=2**62, eval_every=0, log_every=2**62, checkpoint_every=0,
                                 checkpoint_replay=False, tensorboard=False, compile=False)
    if args.small:
        torch.set_num_threads(1)  # tiny networks: intra-op threads cost more than they give (tests/test_sac.py)

    t_start = time.perf_counter()
    env = envs.make(args.env)
    t0 = time.perf_counter()
    goals = _goal_set(args.env, env, args.goals, config.num_train_goals + config.num_eval_goals, config.seed)
    goal_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    trainer = Trainer(args.env, goals, tempfile.mkdtemp(prefix="c3po_speed_"), config)
    build_s = time.perf_counter() - t0
    device = trainer.device
    print(f"{device_name()}; torch on {device}; {args.env}: {config.num_envs} envs, batch {config.batch_size}, "
          f"hidden {config.hidden}, {config.updates_per_step:g} updates per step", flush=True)

    # 2. the collector alone (its compilation happens in the first warm-up steps)
    t0 = time.perf_counter()
    random = uniform_policy(trainer.task.action_low, trainer.task.action_high, device)
    collect_random = _time_collect(trainer, random, iters["warmup"], iters["collect"])
    collect_compile_s = time.perf_counter() - t0
    collect_policy = _time_collect(trainer, trainer.policy, iters["warmup"], iters["collect"])
    print(f"collector: random actions {collect_random['env_steps_per_s']:.0f} env steps/s, policy acting "
          f"{collect_policy['env_steps_per_s']:.0f}", flush=True)

    # fill the replay buffer to the first update
    while trainer.buffer.offered < config.learning_starts:
        batch = trainer.collector.collect(random)
        trainer.buffer.add(batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["terminated"],
                           keep=batch["keep"])
        trainer.sac.obs_norm.update(batch["obs"])

    # 1. and 3.: the update alone, then the whole iteration, for each precision and update variant. The
    # precision is set before anything of its round compiles (compiled kernels keep the precision they were
    # traced with) and dynamo's caches are reset between rounds.
    sample = lambda: trainer.buffer.sample(config.batch_size, trainer.generator)  # noqa: E731
    updates: dict[str, dict[str, Any]] = {}
    loops: dict[str, dict[str, Any]] = {}
    host: dict[str, dict[str, str]] = {}
    for precision in args.precisions:
        if device.type == "cuda":
            torch.set_float32_matmul_precision(PRECISIONS[precision])
        torch._dynamo.reset()
        for mode in args.modes:
            name = f"{mode}, {precision}"
            try:
                fn = trainer.sac.update if mode == "eager" else compiled_update(trainer.sac, mode)
                updates[name] = _time_updates(fn, sample, device, iters["warmup"], iters["update"])
                print(f"update {name}: {updates[name]['updates_per_s']:.1f} updates/s "
                      f"(first call {updates[name]['first_call_s']:.1f} s)", flush=True)
            except Exception as err:  # a compile mode that fails on this device/version is a result too
                updates[name] = {"error": f"{type(err).__name__}: {str(err).splitlines()[0][:500]}"}
                print(f"update {name}: FAILED {updates[name]['error']}", flush=True)
                traceback.print_exc()
                continue
            # The loop right after its update: a failed capture of a later variant leaves the CUDA RNG
            # unusable ("Offset increment outside graph capture"), which measured on an H100 cost every loop.
            trainer.update_fn = fn
            try:
                loops[name] = _time_loop(trainer, iters["warmup"], iters["loop"])
                print(f"loop {name}: {loops[name]['env_steps_per_s']:.0f} env steps/s, "
                      f"{loops[name]['updates_per_s']:.1f} updates/s", flush=True)
                host[name] = _host_wait_check(trainer, 2)  # 4. host waits, each variant after its loop
                print(f"host waits ({name}): {host[name]}", flush=True)
            except Exception as err:
                loops[name] = {"error": f"{type(err).__name__}: {str(err).splitlines()[0][:500]}"}
    # Speed-ups against eager at the same precision, and against the reference: eager in full float32.
    reference = updates.get(f"eager, {args.precisions[0]}", {}).get("updates_per_s")
    for name, r in updates.items():
        same = updates.get(f"eager, {name.split(', ')[1]}", {}).get("updates_per_s")
        if same and "updates_per_s" in r:
            r["speedup_vs_eager"] = r["updates_per_s"] / same
        if reference and "updates_per_s" in r:
            r["speedup_vs_reference"] = r["updates_per_s"] / reference

    result = {
        "device": device_name(), "torch_device": str(device), "torch": torch.__version__, "jax": jax.__version__,
        "env": args.env, "goals": args.goals or "random-walk final states (horizon 128)", "small": args.small,
        "config": {k: v for k, v in dataclasses.asdict(config).items()
                   if k in ("num_envs", "batch_size", "hidden", "updates_per_step", "episode_length", "buffer_size",
                            "learning_starts")},
        "iterations": iters, "goal_generation_s": goal_s, "trainer_build_s": build_s,
        "collector_first_steps_s": collect_compile_s,
        "collector": {"random_actions": collect_random, "policy_acting": collect_policy},
        "update": updates, "loop": loops, "host_waits": host, "wall_s": time.perf_counter() - t_start,
    }
    tag = args.tag or ("cpu" if jax.devices()[0].platform == "cpu" else "gpu") + ("_small" if args.small else "")
    os.makedirs(args.out, exist_ok=True)
    write_json(os.path.join(args.out, f"c3po_speed_{tag}.json"), result)
    md = [f"# C3PO speed: {args.env}, {device_name()}\n",
          f"{config.num_envs} envs, batch {config.batch_size}, networks {config.hidden}, "
          f"{config.updates_per_step:g} updates per vectorised step; torch {torch.__version__}, jax {jax.__version__}. "
          f"Goals: {result['goals']}.\n",
          "## SAC update\n",
          f"Precisions: fp32 is torch's default float32 matmul precision (\"highest\"), tf32 is \"high\" "
          f"(TF32 tensor cores; C3POConfig.tf32). x eager: against eager at the same precision; x reference: "
          f"against eager {args.precisions[0]}.\n",
          markdown_table(["variant", "updates/s", "ms/update", "x eager", "x reference", "first call s", "error"],
                         [[m, r.get("updates_per_s", ""), r.get("ms_per_update", ""), r.get("speedup_vs_eager", ""),
                           r.get("speedup_vs_reference", ""), r.get("first_call_s", ""), r.get("error", "")]
                          for m, r in updates.items()]),
          "## Collector alone\n",
          markdown_table(["actions", "env steps/s", "ms/step"],
                         [["uniform random", collect_random["env_steps_per_s"], collect_random["ms_per_step"]],
                          ["policy", collect_policy["env_steps_per_s"], collect_policy["ms_per_step"]]]),
          "## Full training iteration\n",
          markdown_table(["update variant", "env steps/s", "updates/s", "ms/iteration", "error"],
                         [[m, r.get("env_steps_per_s", ""), r.get("updates_per_s", ""), r.get("ms_per_iteration", ""),
                           r.get("error", "")] for m, r in loops.items()]),
          "## Host waits in the loop\n", "\n".join(f"- {k}: {v}" for k, v in host.items()) + "\n"]
    write_atomic(os.path.join(args.out, f"c3po_speed_{tag}.md"), "\n".join(md))
    print(f"wrote {os.path.join(args.out, f'c3po_speed_{tag}.json')} and .md ({result['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
