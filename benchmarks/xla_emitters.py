"""XLA's CPU fusion emitters on and off (jaxlib 0.10): the hopper step's compile time and step time, each
setting in a fresh process with the compilation cache off, and how far the two settings' observations
drift apart after 100 steps of the same random actions.

    python benchmarks/xla_emitters.py --out benchmarks/results/xla_emitters_cpu

Writes OUT/xla_emitters.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def worker(out: str, num: int, steps: int) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from chronogem import envs

    env = envs.make("hopper")
    state = env.reset(jax.random.key(0), num)
    actions = jax.random.uniform(jax.random.key(1), (steps, num, env.action_dim), minval=-1.0, maxval=1.0)
    t0 = time.perf_counter()
    step = jax.jit(env.step).lower(state, actions[0]).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(step(state, actions[0]))
    t0 = time.perf_counter()
    for t in range(steps):
        state = step(state, actions[t])
    jax.block_until_ready(state.obs)
    np.save(out + ".npy", np.asarray(state.obs))
    with open(out + ".json", "w") as f:
        json.dump({"compile_s": compile_s, "step_ms": 1e3 * (time.perf_counter() - t0) / steps,
                   "xla_flags": os.environ.get("XLA_FLAGS", ""), "jax": jax.__version__,
                   "obs_abs_max": float(jnp.abs(state.obs).max())}, f)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="benchmarks/results/xla_emitters_cpu")
    p.add_argument("--num", type=int, default=64, help="hoppers stepped together (one device)")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        worker(args.worker, args.num, args.steps)
        return
    import numpy as np

    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table

    os.makedirs(args.out, exist_ok=True)
    tmp, rows = tempfile.mkdtemp(prefix="xla_emitters_"), {}
    for setting in ("on", "off", "on", "off"):
        part = os.path.join(tmp, f"{setting}_{len(rows)}")
        flags = f"--xla_force_host_platform_device_count=1 --xla_cpu_use_fusion_emitters={setting == 'on'}".lower()
        subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", part, "--num", str(args.num),
                        "--steps", str(args.steps)], check=True, cwd=ROOT,
                       env={**os.environ, "XLA_FLAGS": flags, "CHRONOGEM_JAX_CACHE": "off"})
        rows[part] = {"emitters": setting, **json.load(open(part + ".json"))}
    parts = list(rows)
    drift = float(np.abs(np.load(parts[0] + ".npy") - np.load(parts[1] + ".npy")).max())
    same = float(np.abs(np.load(parts[0] + ".npy") - np.load(parts[2] + ".npy")).max())
    result = {"device": device_name(), "date": time.strftime("%Y-%m-%d"), "num": args.num, "steps": args.steps,
              "rows": list(rows.values()), "obs_max_difference_on_vs_off": drift,
              "obs_max_difference_on_vs_on": same}
    write_json(os.path.join(args.out, "xla_emitters.json"), result, sort_keys=True)
    table = markdown_table(["fusion emitters", "compile s", "step ms", "largest |obs|"],
                           [[r["emitters"], r["compile_s"], r["step_ms"], r["obs_abs_max"]] for r in rows.values()])
    write_atomic(os.path.join(args.out, "xla_emitters.md"),
                 f"# XLA's CPU fusion emitters on the hopper step: {device_name()}, {result['date']}\n\n"
                 f"{args.num} hoppers on one CPU device, {args.steps} steps of the same uniform random actions, each "
                 "row a fresh process with the compilation cache off.\n\n" + table + "\n\n"
                 f"Largest difference of the final observations, on against off: {drift:.3g}; on against on "
                 f"(the same setting twice): {same:.3g}.\n")
    print(open(os.path.join(args.out, "xla_emitters.md")).read())


if __name__ == "__main__":
    main()
