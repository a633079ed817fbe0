"""How closely the MJX bodies (float32) follow MuJoCo C (float64) on the same model, step by step.

    python studies/mujoco_agreement.py --out benchmarks/results

Same initial states (reset with one key), same uniform random actions; the largest difference over every
body position of every state after 1, 2, 5, 10 and 20 env steps. Variants: the default options, the
default with a converged solver (100 iterations, 50 line-search iterations), and, for the 3-D bodies, the
asset's pyramidal friction cone. Not a timing: any machine gives the same numbers.
"""

from __future__ import annotations

import argparse
import os


CHECKPOINTS = (1, 2, 5, 10, 20)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bodies", nargs="+", default=["hopper", "walker2d", "halfcheetah", "ant", "humanoid"])
    p.add_argument("--num", type=int, default=8, help="states per body")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    import chronogem  # noqa: F401
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import markdown_table
    from chronogem import envs
    from chronogem.envs.locomotion import mujoco_rollout

    variants = {"default": {}, "converged solver": dict(iterations=100, ls_iterations=50)}
    rows, records = [], []
    for body in args.bodies:
        body_variants = dict(variants)
        if body in ("ant", "humanoid"):
            body_variants["pyramidal cone"] = dict(cone="pyramidal")
        for label, overrides in body_variants.items():
            env = envs.make(body, **overrides)
            step = jax.jit(env.step)
            s0 = env.reset(jax.random.key(0), args.num)
            acts = np.asarray(jax.random.uniform(jax.random.key(1), (CHECKPOINTS[-1], args.num, env.action_dim),
                                                 jnp.float32, env.action_low, env.action_high))
            s, errs = s0, {}
            for t in range(1, CHECKPOINTS[-1] + 1):
                s = step(s, acts[t - 1])
                if t in CHECKPOINTS:
                    ref = mujoco_rollout(env, s0.physics, acts[:t])
                    errs[t] = float(np.abs(np.asarray(s.obs) - ref).max())
            records.append({"body": body, "variant": label, "max_abs_error_after_steps": errs})
            rows.append([body, label] + [errs[t] for t in CHECKPOINTS])
            print(rows[-1], flush=True)
    write_json(os.path.join(args.out, "mujoco_agreement.json"), {"num_states": args.num, "results": records}, sort_keys=True)
    md = ("# MJX (float32) vs MuJoCo C (float64): largest body-position difference\n\n"
          f"{args.num} states per body from reset, the same uniform random actions; metres.\n\n"
          + markdown_table(["body", "variant"] + [f"after {t} steps" for t in CHECKPOINTS], rows))
    write_atomic(os.path.join(args.out, "mujoco_agreement.md"), md)
    print(md)


if __name__ == "__main__":
    main()
