"""Env steps per second for each body and batch size, raw and with a JAX<->torch bridge round trip per
step, plus the share of each physics option in the speed-up over the assets as shipped.

    python benchmarks/env_throughput.py --out benchmarks/results            # everything (GPU)
    python benchmarks/env_throughput.py --bodies hopper --log2-batches 8 10 --no-ablation   # CPU smoke

Everything is compiled first (ahead of time, in a thread pool, since XLA compiles one model per thread),
then timed one configuration at a time with ``block_until_ready``; warm-up never counts. The raw loop
calls the compiled step on a fixed action batch; the bridge loop calls the same compiled step, but each
step hands the observations to torch and takes the actions back from torch (a torch op that depends on
the observations), so the ratio of the two is the bridge's cost. Results go to ``OUT/env_throughput_TAG.json``
and ``.md`` with the device name.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import math
import os
import time


# Ablation variants, cumulative: each adds one option to the previous one. The last is the default.
ABLATION: tuple[tuple[str, dict], ...] = (
    ("as shipped", dict(integrator=None, solver=None, iterations=None, ls_iterations=None,
                        eulerdamp=None, self_collision=None, cone=None)),
    ("+ Euler", dict(integrator="euler", solver=None, iterations=None, ls_iterations=None,
                     eulerdamp=None, self_collision=None, cone=None)),
    ("+ Newton 1 it / 4 ls", dict(integrator="euler", solver="newton", iterations=1, ls_iterations=4,
                                   eulerdamp=None, self_collision=None, cone=None)),
    ("+ eulerdamp off", dict(integrator="euler", solver="newton", iterations=1, ls_iterations=4,
                             eulerdamp=False, self_collision=None, cone=None)),
    ("+ no self-collision", dict(integrator="euler", solver="newton", iterations=1, ls_iterations=4,
                                 eulerdamp=False, self_collision=False, cone=None)),
    ("default (+ body's cone)", {}),
)
BODIES = ("hopper", "walker2d", "halfcheetah", "ant", "humanoid")


@dataclasses.dataclass(frozen=True)
class Job:
    body: str
    variant: str
    num: int
    overrides: tuple[tuple[str, object], ...]


def _is_oom(err: BaseException) -> bool:
    text = str(err)
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bodies", nargs="+", default=list(BODIES), help="bodies to measure")
    p.add_argument("--log2-batches", nargs="+", type=int, default=[10, 12, 14, 16, 17, 18, 19],
                   help="batch sizes (as powers of two) of the main table, with the default options")
    p.add_argument("--ablation-log2-batch", type=int, default=14,
                   help="batch size (power of two) of the option ablation")
    p.add_argument("--no-ablation", action="store_true", help="skip the option ablation")
    p.add_argument("--ablation-bodies", nargs="+", default=None, help="bodies of the ablation (default: --bodies)")
    p.add_argument("--no-bridge", action="store_true", help="skip the bridge round-trip loop")
    p.add_argument("--target-seconds", type=float, default=1.0, help="timed seconds per measurement")
    p.add_argument("--compile-threads", type=int, default=max(1, (os.cpu_count() or 2) - 1))
    p.add_argument("--xla-triton-gemm", action="store_true",
                   help="set XLA_FLAGS=--xla_gpu_triton_gemm_any=true before JAX starts")
    p.add_argument("--out", default="benchmarks/results", help="folder for the JSON and markdown results")
    p.add_argument("--tag", default=None, help="file-name suffix (default: cpu or gpu)")
    return p


def _jobs(args: argparse.Namespace) -> list[Job]:
    """The main table's jobs (default options at every batch), then the ablation's."""
    jobs = [Job(b, "default", 2**k, ()) for b in args.bodies for k in args.log2_batches]
    if not args.no_ablation:
        ablation_bodies = args.ablation_bodies or args.bodies
        if args.ablation_log2_batch not in args.log2_batches:
            jobs += [Job(b, "default", 2**args.ablation_log2_batch, ()) for b in ablation_bodies]
        jobs += [Job(b, label, 2**args.ablation_log2_batch, tuple(sorted(ov.items())))
                 for b in ablation_bodies for label, ov in ABLATION if ov]
    return jobs


def _compile(env, num: int):
    """``env.step`` compiled ahead of time for a batch of ``num``, and the seconds it took."""
    import jax
    import jax.numpy as jnp

    t0 = time.perf_counter()
    state_spec = jax.eval_shape(lambda k: env.reset(k, num), jax.random.key(0))
    act_spec = jax.ShapeDtypeStruct((num, env.action_dim), jnp.float32)
    return jax.jit(env.step).lower(state_spec, act_spec).compile(), time.perf_counter() - t0


def _loop_seconds(step, state, action, n: int, bridged_action=None):
    """Seconds for ``n`` compiled steps after two warm-ups, raw or (``bridged_action``, a torch tensor) with
    the observations handed to torch and the actions back every step. Returns (seconds, last state)."""
    import jax

    from chronogem import bridge

    def one(state):
        if bridged_action is None:
            return step(state, action)
        obs_t = bridge.to_torch(state.obs)
        return step(state, bridge.to_jax(bridged_action + 0.0 * obs_t[:, :1]))

    for _ in range(2):  # warm-up
        state = one(state)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(n):
        state = one(state)
    jax.block_until_ready(state)
    return time.perf_counter() - t0, state


def _measure(job: Job, env, step, state, args: argparse.Namespace, torch_device: str) -> dict:
    """The raw loop's (and for the default options the bridge loop's) throughput of one compiled job."""
    import jax

    from chronogem import bridge, envs

    record: dict = {}
    action = envs.uniform_actions(env, jax.random.key(1), job.num)
    once, state = _loop_seconds(step, state, action, 1)
    n = int(min(500, max(3, args.target_seconds / max(once, 1e-6))))
    raw, state = _loop_seconds(step, state, action, n)
    record["raw_env_steps_per_s"] = job.num * n / raw
    record["raw_physics_steps_per_s"] = record["raw_env_steps_per_s"] * env.n_substeps
    if not args.no_bridge and job.variant == "default":
        action_t = bridge.to_torch(action).clone().to(torch_device)
        bridged, state = _loop_seconds(step, state, action, n, bridged_action=action_t)
        record["bridge_env_steps_per_s"] = job.num * n / bridged
        record["bridge_over_raw_time"] = bridged / raw
    record["timed_steps"] = n
    return record


def _initial_state(cache: dict, key: tuple, env, num: int):
    """``num`` states dealt from one reset of 1024 per env (kept in ``cache``)."""
    import jax
    import jax.numpy as jnp

    from chronogem import envs

    if key not in cache:
        cache[key] = jax.jit(lambda k: env.reset(k, 1024))(jax.random.key(0))
    return envs.take(cache[key], jnp.arange(num) % 1024)


def main() -> None:
    args = _parser().parse_args()
    if args.xla_triton_gemm:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_gpu_triton_gemm_any=true").strip()

    import jax
    import torch

    import chronogem  # noqa: F401
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table
    from chronogem import envs

    platform = jax.devices()[0].platform
    tag = args.tag or ("gpu" if platform == "gpu" else "cpu")
    torch_device = "cuda" if platform == "gpu" and torch.cuda.is_available() else "cpu"
    dev = device_name()
    print(f"device: {dev}; torch on {torch_device}", flush=True)
    jobs = _jobs(args)
    # Building envs (MuJoCo compile + put_model) is quick: on the main thread.
    made = {key: envs.make(key[0], **dict(key[1])) for key in dict.fromkeys((j.body, j.overrides) for j in jobs)}
    # Everything compiles first, in parallel; timing starts only when no compile thread is left, because
    # compile threads competing for the host's CPUs disturbed the timed loops badly (seen on the first GPU
    # run: hopper's default and an identical variant differed eightfold).
    pool = concurrent.futures.ThreadPoolExecutor(args.compile_threads)
    futures = {job: pool.submit(_compile, made[(job.body, job.overrides)], job.num) for job in jobs}
    concurrent.futures.wait(list(futures.values()))
    base_states: dict[tuple, object] = {}
    rows: list[dict] = []
    results_path = os.path.join(args.out, f"env_throughput_{tag}")
    skip_from: dict[tuple, int] = {}
    for job in jobs:
        body_key = (job.body, job.overrides)
        env = made[body_key]
        record = {"body": job.body, "variant": job.variant, "batch": job.num,
                  "physics_steps_per_env_step": env.n_substeps}
        err = futures[job].exception()  # a batch too large to compile is recorded, not fatal
        if err is not None or job.num >= skip_from.get(body_key, math.inf):
            record["error"] = ("out of memory" if _is_oom(err) else repr(err)[:300]) if err is not None else (
                "skipped after a smaller batch failed")
            rows.append(record)
            print(job.body, job.variant, job.num, record["error"], flush=True)
            continue
        step, record["compile_s"] = futures[job].result()
        try:
            record.update(_measure(job, env, step, _initial_state(base_states, body_key, env, job.num), args,
                                   torch_device))
        except Exception as err:
            if not _is_oom(err):
                raise
            record["error"] = "out of memory"
            skip_from[body_key] = job.num
        rows.append(record)
        print({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in record.items()}, flush=True)
        payload = {"device": dev, "tag": tag, "xla_flags": os.environ.get("XLA_FLAGS", ""), "jax": jax.__version__,
                   "ablation_batch": None if args.no_ablation else 2**args.ablation_log2_batch, "results": rows}
        write_json(results_path + ".json", payload, sort_keys=True)
    pool.shutdown()
    write_atomic(results_path + ".md", render_markdown(payload, markdown_table))
    print(open(results_path + ".md").read())


def render_markdown(payload: dict, markdown_table) -> str:
    rows = payload["results"]
    out = [f"# Env throughput ({payload['tag']})\n", f"Device: **{payload['device']}**, jax {payload['jax']}"
           + (f", XLA_FLAGS=`{payload['xla_flags']}`" if payload["xla_flags"] else "") + ".\n",
           "Env steps per second after compilation (one env step = action repeat x frame skip physics steps);"
           " the bridge loop hands observations to torch and actions back every step.\n"]
    table = []
    for r in rows:
        if r["variant"] != "default":
            continue
        table.append([r["body"], f"2^{int(math.log2(r['batch']))}", r.get("physics_steps_per_env_step"),
                      r.get("raw_env_steps_per_s", r.get("error", "")), r.get("raw_physics_steps_per_s", ""),
                      r.get("bridge_env_steps_per_s", ""), r.get("bridge_over_raw_time", ""),
                      r.get("compile_s", "")])
    out.append(markdown_table(["body", "batch", "physics steps / env step", "env steps/s", "physics steps/s",
                               "env steps/s with bridge", "bridge time / raw time", "compile s"], table))
    ablation = [r for r in rows if r["batch"] == payload["ablation_batch"]]
    if payload["ablation_batch"]:
        out.append("\n## Share of each option in the speed-up (cumulative, one batch size)\n")
        order = [label for label, _ in ABLATION]
        table = []
        for body in dict.fromkeys(r["body"] for r in ablation):
            by_variant = {("default (+ body's cone)" if r["variant"] == "default" else r["variant"]): r
                          for r in ablation if r["body"] == body}
            speeds = [by_variant.get(v, {}).get("raw_physics_steps_per_s") for v in order]
            if not speeds[0] or not speeds[-1]:
                continue
            total = math.log(speeds[-1] / speeds[0])
            prev = speeds[0]
            for label, s in zip(order, speeds):
                share = "" if (s is None or prev is None or label == order[0] or total == 0) else math.log(s / prev) / total
                table.append([body, label, f"2^{int(math.log2(payload['ablation_batch']))}",
                              s if s else "", (s / speeds[0]) if s else "", share])
                prev = s
        out.append(markdown_table(["body", "variant", "batch", "physics steps/s", "speed-up over shipped",
                                   "share of log speed-up"], table))
    return "\n".join(out)


if __name__ == "__main__":
    main()
