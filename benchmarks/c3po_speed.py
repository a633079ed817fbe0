"""C3PO's training iteration at the paper's sizes, every update mode side by side in one run, with the device.

    python benchmarks/c3po_speed.py --out benchmarks/results/c3po_speed_gpu      # GPU: hopper, then walker2d, ant
    python benchmarks/c3po_speed.py --baseline-root .old --out ...               # and the loop of another checkout
    python benchmarks/c3po_speed.py --small --out /tmp/c3po_speed                # CPU smoke test, tiny sizes

Each variant (env, update mode, precision) runs in a fresh process, so that one variant's CUDA graphs,
compiled kernels or a failed capture cannot touch the next. In each, after its own warm-up (compilation and
graph capture never count), synchronising with ``torch.cuda.synchronize`` and ``jax.block_until_ready``:

1. the collector alone, the policy acting: env steps per second (the env side's share of an iteration);
2. the full C3PO iteration (``Trainer.step``: act, env step, the iteration's updates, rewards, curriculum,
   replay): env steps and updates per second;
3. the updates alone (``Loop.run_updates`` with the iteration's 32 updates, sampling included): updates per
   second, and the achieved TFLOP/s of the matrix products (their FLOPs counted on one eager update by
   ``torch.utils.flop_counter``);
4. whether an iteration waits on the host: two iterations under ``torch.cuda.set_sync_debug_mode("error")``.

``--baseline-root DIR`` also times the loop of the checkout in DIR (its own benchmarks/c3po_speed.py with its
default update mode), as the reference of the speed-ups. Paper sizes: 1024 envs, batch 1024, 4 x 1024
networks, 32 updates per vectorised step. Goals: ``--goals`` for the first env, else random-walk final
states (the speed does not depend on which goals are pursued).

Writes OUT/c3po_speed.json, .md and .png (env steps per second of every variant).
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

# A variant's optional fourth field: inductor's tuning for the compiled modes, set in the worker's environment
# before torch is imported (max-autotune: triton matmul templates benchmarked against cuBLAS, with the bias and
# ReLU fused into the product's epilogue; cd: coordinate-descent tuning of every kernel's launch parameters).
TUNINGS = {"": {}, "autotune": {"TORCHINDUCTOR_MAX_AUTOTUNE": "1"},
           "autotune-cd": {"TORCHINDUCTOR_MAX_AUTOTUNE": "1", "TORCHINDUCTOR_COORDINATE_DESCENT_TUNING": "1"}}

DEFAULT_VARIANTS = ["hopper:cuda-graph:tf32", "hopper:cuda-graph:bf16", "hopper:cuda-graph-compiled:bf16",
                    "walker2d:cuda-graph:tf32", "ant:cuda-graph:tf32"]


def parse_variant(variant: str) -> tuple[str, str, str, str]:
    """ENV:MODE:PRECISION[:TUNING] -> (env, mode, precision, tuning); tuning "" when absent."""
    parts = variant.split(":")
    if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] not in TUNINGS):
        raise SystemExit(f"c3po_speed: a variant is ENV:MODE:PRECISION[:TUNING] with TUNING one of "
                         f"{sorted(t for t in TUNINGS if t)}, got {variant!r}")
    return parts[0], parts[1], parts[2], parts[3] if len(parts) == 4 else ""


def _sync(device: Any) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _goal_set(env_name: str, env: Any, path: str | None, num: int, seed: int) -> Any:
    import torch

    from chronogem import bridge
    from chronogem.baselines import RandomWalkConfig, random_walk_goals
    from chronogem.dataset import GoalSet, load_goals

    if path:
        return load_goals(path, env=env_name)
    state, info = random_walk_goals(env, RandomWalkConfig(num_states=num, horizon=128, seed=seed))
    return GoalSet(bridge.to_torch(state.obs).cpu().to(torch.float32), {}, {"env": env_name, "method": "random_walk",
                                                                             **info})


def _config(small: bool, mode: str, precision: str) -> Any:
    from c3po.config import C3POConfig, with_settings

    config = C3POConfig()
    if small:
        config = with_settings(config, num_envs=16, batch_size=64, hidden=(32, 32), learning_starts=64,
                               buffer_size=4096, updates_per_step=2.0, num_train_goals=64, num_eval_goals=8)
    return with_settings(config, total_env_steps=2**62, eval_every=0, log_every=2**62, checkpoint_every=0,
                         checkpoint_replay=False, tensorboard=False, update_mode=mode, precision=precision)


def _timed(fn: Any, iters: int, device: Any, state: Any) -> float:
    """Seconds per call of ``fn`` over ``iters`` calls, synchronised before and after."""
    import jax

    jax.block_until_ready(state())
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(iters):
        fn()
    jax.block_until_ready(state())
    _sync(device)
    return (time.perf_counter() - t0) / iters


def _update_flops(trainer: Any) -> int:
    """FLOPs of one SAC update at the trainer's sizes (matrix products, as torch's counter counts them)."""
    from torch.utils.flop_counter import FlopCounterMode

    sample = trainer.buffer.sample(trainer.local_batch, trainer.generator)
    with FlopCounterMode(display=False) as counter:
        trainer.sac.update(sample)
    return int(counter.get_total_flops())


def worker(env_name: str, mode: str, precision: str, goals: str | None, small: bool, iters: int) -> dict[str, Any]:
    """One variant, measured in this process (see the module docstring)."""

    import c3po  # noqa: F401  (imports chronogem first: JAX's memory setting)
    from chronogem.precision import matmul_precision

    from chronogem import bridge

    config = _config(small, mode, precision)
    device = bridge.learner_device(None)
    # The precision in force as the training loop holds it (``Trainer.run``): calling ``Trainer.step``
    # directly leaves torch's process default (full float32), which measured TF32 rows at half the
    # loop's own speed (H100, 2026-12-22).
    with matmul_precision(precision, device):
        return _measure(env_name, mode, precision, goals, small, iters, config)


def _measure(env_name: str, mode: str, precision: str, goals: str | None, small: bool, iters: int,
             config: Any) -> dict[str, Any]:
    import jax
    import torch

    from chronogem.report import device_name
    from c3po.train import Trainer
    from chronogem import envs

    env = envs.make(env_name)
    goal_set = _goal_set(env_name, env, goals, config.num_train_goals + config.num_eval_goals, config.sac.seed)
    trainer = Trainer(env_name, goal_set, tempfile.mkdtemp(prefix="c3po_speed_"), config)
    loop, device = trainer.loop, trainer.device
    state = lambda: trainer.collector.state  # noqa: E731
    out: dict[str, Any] = {"env": env_name, "mode": loop.mode, "precision": precision, "device": device_name(),
                           "torch": torch.__version__, "jax": jax.__version__,
                           "float32_matmul": torch.get_float32_matmul_precision()}

    t0 = time.perf_counter()
    policy = trainer.policy
    for _ in range(5):  # the collector's compilation
        trainer.collector.collect(policy)
    out["collector_compile_s"] = time.perf_counter() - t0
    dt = _timed(lambda: trainer.collector.collect(policy), iters, device, state)
    out["collector_env_steps_per_s"] = config.num_envs / dt

    while not loop.learning():  # fill the replay to the first update (random actions, no updates)
        trainer.step()
    t0 = time.perf_counter()
    for _ in range(5):  # eager warm-up updates, then the capture or compilation
        trainer.step()
    _sync(device)
    out["warmup_s"] = time.perf_counter() - t0
    updates0, steps0 = trainer.updates, trainer.env_steps
    dt = _timed(trainer.step, iters, device, state)
    out["loop_env_steps_per_s"] = (trainer.env_steps - steps0) / (dt * iters)
    out["loop_updates_per_s"] = (trainer.updates - updates0) / (dt * iters)
    out["ms_per_iteration"] = 1e3 * dt

    block = max(1, int(config.sac.updates_per_step))
    dt = _timed(lambda: loop.run_updates(block), max(iters // 2, 2), device, state)
    out["updates_per_s"] = block / dt
    out["ms_per_update"] = 1e3 * dt / block
    out["gflop_per_update"] = _update_flops(trainer) / 1e9
    out["tflop_per_s"] = out["gflop_per_update"] * out["updates_per_s"] / 1e3

    if device.type == "cuda":
        torch.cuda.set_sync_debug_mode("error")
        try:
            for _ in range(2):
                trainer.step()
            _sync(device)
            out["host_sync"] = "none"
        except Exception as err:  # the first synchronising op raises; record which
            out["host_sync"] = f"{type(err).__name__}: {str(err).splitlines()[0][:300]}"
        finally:
            torch.cuda.set_sync_debug_mode("default")
    out["loss_finite"] = bool(all(torch.isfinite(v).item() for v in loop.losses.values()))
    return out


def baseline(root: str, goals: str | None, out: str, iters: int, small: bool) -> dict[str, Any]:
    """The loop of the checkout in ``root``, timed by its own benchmark script (its loop table's first row)."""
    parts = os.path.join(out, "parts", "baseline")
    cmd = [sys.executable, os.path.join(root, "benchmarks", "c3po_speed.py"), "--out", parts, "--tag", "baseline",
           "--modes", "reduce-overhead", "--precisions", "tf32", "--loop-iters", str(iters)]
    cmd += ["--small"] if small else []
    cmd += ["--goals", goals] if goals else []
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True)
    log = proc.stdout + proc.stderr
    path = os.path.join(parts, "c3po_speed_baseline.json")
    if proc.returncode or not os.path.exists(path):
        return {"env": "hopper", "mode": "reference loop",  # its script's env "precision": "tf32",
                "error": f"exit {proc.returncode}: {_tail(log)}"}
    saved = json.load(open(path))
    name, loop = next(iter(saved["loop"].items()))
    return {"env": saved["env"], "mode": f"reference loop ({name})", "precision": "tf32", "device": saved["device"],
            "loop_env_steps_per_s": loop.get("env_steps_per_s"), "loop_updates_per_s": loop.get("updates_per_s"),
            "ms_per_iteration": loop.get("ms_per_iteration"), "error": loop.get("error"),
            "updates_per_s": saved["update"].get(name, {}).get("updates_per_s"),
            "collector_env_steps_per_s": saved["collector"]["policy_acting"]["env_steps_per_s"]}


def _tail(log: str, lines: int = 3) -> str:
    """The last lines of a failed process's output, joined, for its error row (why it failed)."""
    kept = [line.strip() for line in log.strip().splitlines() if line.strip()][-lines:]
    return " | ".join(kept)[-600:]


def _run_worker(variant: str, args: argparse.Namespace, first_env: str) -> dict[str, Any]:
    env, mode, precision, tuning = parse_variant(variant)
    path = os.path.join(args.out, "parts", variant.replace(":", "_") + ".json")
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", variant, "--json", path, "--iters", str(args.iters)]
    cmd += ["--small"] if args.small else []
    cmd += ["--goals", args.goals] if args.goals and env == first_env else []
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.variant_timeout,
                              env={**os.environ, **TUNINGS[tuning]})
    except subprocess.TimeoutExpired as err:  # a hung variant is a row that says so, never a hung benchmark
        log = (err.stdout or b"").decode(errors="replace") if isinstance(err.stdout, bytes) else (err.stdout or "")
        return {"env": env, "mode": mode, "precision": precision, "tuning": tuning,
                "error": f"no result within {args.variant_timeout} s: {_tail(log)}"}
    sys.stdout.write(proc.stdout)
    if proc.returncode or not os.path.exists(path):
        return {"env": env, "mode": mode, "precision": precision, "tuning": tuning,
                "error": f"exit {proc.returncode}: {_tail(proc.stdout + proc.stderr)}"}
    result = json.load(open(path))
    result["process_s"] = time.perf_counter() - t0
    result["tuning"] = tuning
    return result


def _report(rows: list[dict[str, Any]], out: str, small: bool) -> None:
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import markdown_table
    from chronogem.plots import bar_chart

    devices = sorted({r["device"] for r in rows if r.get("device")})
    # Error rows carry env, mode, precision and error only: every other key is read with .get.
    reference = {r.get("env"): r["loop_env_steps_per_s"] for r in rows
                 if str(r.get("mode", "")).startswith("reference") and r.get("loop_env_steps_per_s")}
    for r in rows:
        ref = reference.get(r.get("env"))
        if ref and r.get("loop_env_steps_per_s"):
            r["x_reference"] = r["loop_env_steps_per_s"] / ref
    write_json(os.path.join(out, "c3po_speed.json"), {"devices": devices, "small": small, "rows": rows}, sort_keys=True)
    keys = ["env", "mode", "tuning", "precision", "float32_matmul", "loop_env_steps_per_s", "loop_updates_per_s", "ms_per_iteration",
            "x_reference", "updates_per_s", "ms_per_update", "tflop_per_s", "collector_env_steps_per_s",
            "host_sync", "error"]
    header = ["env", "update mode", "inductor tuning", "precision", "float32 matmul", "iteration: env steps/s", "iteration: updates/s", "ms/iteration",
              "x reference loop", "updates alone: /s", "ms/update", "TFLOP/s", "collector alone: env steps/s",
              "host syncs", "error"]
    sizes = "16 envs, batch 64, 2 x 32 networks, 2 updates per step" if small else \
        "1024 envs, batch 1024, 4 x 1024 networks, 32 updates per vectorised step"
    md = [f"# C3PO training iteration: {', '.join(devices) or 'no device'}\n",
          f"{sizes}. Each row is a fresh process; the reference loop is another checkout's, timed by its own "
          f"script. TFLOP/s counts the matrix products of the updates alone.\n",
          markdown_table(header, [[r.get(k, "") if r.get(k) is not None else "" for k in keys] for r in rows])]
    write_atomic(os.path.join(out, "c3po_speed.md"), "\n".join(md))
    done = [r for r in rows if r.get("loop_env_steps_per_s")]
    if done:
        bar_chart(os.path.join(out, "c3po_speed.png"),
                  [f"{r['env']}\n{r['mode']}\n{r['precision']} {r.get('tuning', '')}".strip() for r in done],
                  [r["loop_env_steps_per_s"] for r in done], ylabel="env steps / s (full iteration)",
                  title=f"C3PO iteration, {', '.join(devices)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", nargs="+", default=None,
                   help="ENV:MODE:PRECISION[:TUNING] each, TUNING autotune or autotune-cd (default: " + " ".join(DEFAULT_VARIANTS) + "; --small: hopper "
                        "eager)")
    p.add_argument("--goals", default=None, help="goal dataset of the first variant's env (default: random walk)")
    p.add_argument("--baseline-root", default=None, help="a checkout whose loop is timed as the reference")
    p.add_argument("--out", default="benchmarks/results/c3po_speed", help="results folder")
    p.add_argument("--small", action="store_true", help="tiny sizes for a CPU smoke test")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per measurement")
    p.add_argument("--variant-timeout", type=float, default=600.0,
                   help="seconds a variant's process may take before its row records the timeout")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--json", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()

    if args.worker:
        env, mode, precision, _ = parse_variant(args.worker)  # the tuning is in this process's environment
        if args.small:
            import torch

            torch.set_num_threads(1)  # tiny networks: intra-op threads cost more than they give
        result = worker(env, mode, precision, args.goals, args.small, args.iters)
        from chronogem.files import write_json

        write_json(args.json, result, sort_keys=True)
        print(f"{args.worker}: {result['loop_env_steps_per_s']:.0f} env steps/s, {result['loop_updates_per_s']:.0f} "
              f"updates/s in the iteration; updates alone {result['updates_per_s']:.0f}/s "
              f"({result['tflop_per_s']:.1f} TFLOP/s); collector alone {result['collector_env_steps_per_s']:.0f}",
              flush=True)
        # The result is written: skip the interpreter's exit handlers, where inductor's compile-worker pool
        # hung a process for minutes on an H100 (2026-12-22, pytorch/pytorch#162199).
        sys.stderr.flush()
        os._exit(0)

    variants = args.variants or (["hopper:eager:fp32"] if args.small else DEFAULT_VARIANTS)
    for variant in variants:  # a misspelt variant stops here, before any process runs
        parse_variant(variant)
    os.makedirs(os.path.join(args.out, "parts"), exist_ok=True)
    rows: list[dict[str, Any]] = []
    first_env = variants[0].split(":")[0]
    if args.baseline_root:
        rows.append(baseline(os.path.abspath(args.baseline_root), args.goals, args.out, args.iters, args.small))
        print(f"reference loop: {rows[-1]}", flush=True)
        _report(rows, args.out, args.small)
    for variant in variants:
        rows.append(_run_worker(variant, args, first_env))
        if "error" in rows[-1] and not rows[-1].get("loop_env_steps_per_s"):
            print(f"{variant}: FAILED {rows[-1]['error']}", flush=True)
        _report(rows, args.out, args.small)  # after every variant: a run cut short keeps what it measured
    print(open(os.path.join(args.out, "c3po_speed.md")).read())


if __name__ == "__main__":
    main()
