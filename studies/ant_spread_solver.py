"""Does ChronoGEM's ant spread come from the cheap solver? ChronoGEM on ant with the default physics
options (1 Newton iteration, 4 line-search iterations) and with a converged solver (30 and 30), same
seed and settings, on the CPU; prints the spread of the final roots (distance from the start, torso
height). Small scale (N=256, K=4, T=60): minutes per variant on 2 cores.

    python studies/ant_spread_solver.py > benchmarks/results/ant_spread_solver_cpu_log.txt
"""

from __future__ import annotations

import time

import numpy as np

import chronogem  # noqa: F401
from chronogem import envs
from chronogem.explorer import Explorer, ExplorerConfig

CFG = ExplorerConfig(num_states=256, branching=4, horizon=60, batch_size=512,
                     density_hparams=(("hidden_features", 64), ("num_layers", 4), ("backend", "zuko")))
VARIANTS = [("default", {}), ("converged solver", dict(iterations=30, ls_iterations=30))]


def main() -> None:
    for name, overrides in VARIANTS:
        env = envs.make("ant", **overrides)
        t0 = time.time()
        result = Explorer(env, CFG).run(progress=False)
        q = np.asarray(result.states.physics["qpos"])
        d = np.hypot(q[:, 0], q[:, 1])
        print(f"{name:24s} {time.time() - t0:5.0f}s dist p50/p99/max {np.percentile(d, 50):.2f}/"
              f"{np.percentile(d, 99):.2f}/{d.max():.2f}  z p50/p99/max {np.median(q[:, 2]):.2f}/"
              f"{np.percentile(q[:, 2], 99):.2f}/{q[:, 2].max():.2f}", flush=True)


if __name__ == "__main__":
    main()
