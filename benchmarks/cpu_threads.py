"""Torch's CPU threads for the maze explorer's density fit, with JAX beside it on the CPU.

    python benchmarks/cpu_threads.py --out benchmarks/results

One fit step is what ``chronogem explore --env maze`` runs each step: ``density.fit`` of the maze's NSF
(``chronogem.explorer.env_defaults("maze")``: nflows, 3 layers of 32, lr 1e-3) on the N*K = 8192 candidates,
fit_epochs = 4 passes of 2048-row minibatches (16 Adam steps), warm-started from the previous step, run
eagerly here (the maze's default compiles it: docs/maze.md). It is
timed at 1 thread, 2 threads and torch's default, in two settings:

- ``alternating``: as in the explorer, each fit follows the JAX step that branches the N states into the
  N*K candidates (the fit starts once JAX's result is ready);
- ``concurrent``: besides that, a background thread keeps JAX busy with maze steps of 2^17 points
  (XLA's CPU client releases the GIL while it computes): what a second job on the machine, or JAX work
  dispatched ahead, does to the fit.

The thread counts take turns within each round, so a change in the machine's load (it is shared) falls on
all of them alike; warm-up steps never count. The report gives the median and the minimum over the rounds,
the load average before and after, and the count ``chronogem.cpu_threads.torch_cpu_threads`` chooses.
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time
from typing import Any, Callable



def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=5, help="timed fit steps per (setting, thread count)")
    p.add_argument("--warmup", type=int, default=2, help="untimed fit steps per (setting, thread count)")
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts beside the default")
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--tag", default="cpu")
    return p


def _fit_stepper(config: Any, env: Any) -> tuple[Callable[[], float], Any]:
    """A function running one explorer step's JAX branch then its fit (returns the fit's seconds), and the
    population it branches: 200 random steps from the start, spread like a population some way into a run."""
    import jax
    import jax.numpy as jnp
    import torch

    from chronogem import bridge, density, envs

    n, k = config.num_states, config.branching

    @jax.jit
    def branch(key: jax.Array, pos: jax.Array) -> jax.Array:
        state = envs.State(physics={"pos": jnp.repeat(pos, k, axis=0)}, obs=jnp.repeat(pos, k, axis=0))
        return env.step(state, envs.uniform_actions(env, key, n * k)).obs  # (n * k, 2)

    pos = jax.jit(lambda key: envs.random_walk(env, key, n, 200)[-1])(jax.random.key(0))
    torch.manual_seed(0)
    model = density.make(config.density, 2, **dict(config.density_hparams), lr=config.lr, batch_size=config.batch_size)
    optimizer = density.make_optimizer(model)
    generator = torch.Generator().manual_seed(0)
    keys = iter(jax.random.split(jax.random.key(1), 10_000))

    def fit_step() -> float:
        obs = branch(next(keys), pos)
        jax.block_until_ready(obs)
        obs_t = bridge.to_torch(obs)
        t0 = time.perf_counter()
        density.fit(model, obs_t, epochs=config.fit_epochs, optimizer=optimizer, generator=generator)
        return time.perf_counter() - t0

    return fit_step, pos


def _busy_jax(env: Any, pos: Any) -> Callable[[], Callable[[], None]]:
    """A starter of a background thread that keeps JAX computing maze steps of 2^17 points (compiled here,
    before any timing); starting returns the function that stops it."""
    import jax
    import jax.numpy as jnp

    from chronogem import envs

    busy = jax.jit(lambda key, p: envs.rollout(env, envs.State(physics={"pos": p}, obs=p),
                                               jax.random.uniform(key, (20,) + p.shape, jnp.float32, -1, 1))[0].obs)
    big = jnp.tile(pos, (2**17 // pos.shape[0], 1))
    jax.block_until_ready(busy(jax.random.key(2), big))

    def start() -> Callable[[], None]:
        stop = threading.Event()

        def loop() -> None:
            key = jax.random.key(3)
            while not stop.is_set():
                key, sub = jax.random.split(key)
                jax.block_until_ready(busy(sub, big))

        worker = threading.Thread(target=loop, daemon=True)
        worker.start()
        return lambda: (stop.set(), worker.join())

    return start


def _time_all(fit_step: Callable[[], float], counts: dict[str, int], args: argparse.Namespace,
              start_busy: Callable[[], Callable[[], None]]) -> dict[tuple[str, str], list[float]]:
    """Fit-step seconds per (setting, thread label); the thread counts take turns within each round."""
    import torch

    times: dict[tuple[str, str], list[float]] = {}
    for setting in ("alternating", "concurrent"):
        stop = start_busy() if setting == "concurrent" else None
        for threads in counts.values():
            torch.set_num_threads(threads)
            for _ in range(args.warmup):
                fit_step()
        for _ in range(args.rounds):
            for label, threads in counts.items():
                torch.set_num_threads(threads)
                times.setdefault((setting, label), []).append(fit_step())
        if stop is not None:
            stop()
    return times


def _report(args: argparse.Namespace, config: Any, facts: dict[str, Any], times: dict[tuple[str, str], list[float]],
            counts: dict[str, int]) -> None:
    """cpu_threads_TAG.json and .md."""
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import markdown_table

    n_k = config.num_states * config.branching
    rows, results = [], []
    for (setting, label), ts in times.items():
        med, best = statistics.median(ts), min(ts)
        rows.append([setting, label, f"{med:.3f}", f"{best:.3f}", f"{max(ts):.3f}"])
        results.append({"setting": setting, "threads": counts[label], "label": label, "median_s": med,
                        "min_s": best, "max_s": max(ts), "times_s": ts})
    base = os.path.join(args.out, f"cpu_threads_{args.tag}")
    f = facts
    write_json(base + ".json", {**f, "rounds": args.rounds, "warmup": args.warmup,
                                "fit": {"density": config.density, "hparams": dict(config.density_hparams),
                                        "candidates": n_k, "batch_size": config.batch_size,
                                        "fit_epochs": config.fit_epochs, "lr": config.lr}, "results": results}, sort_keys=True)
    md = (f"# Torch CPU threads for the maze explorer's density fit, JAX beside it\n\n"
          f"Device: **{f['device']}** ({f['cpus']} CPUs available; torch {f['torch']}, its default "
          f"{f['torch_default_threads']} threads; JAX {f['jax']} on the CPU). One fit step: {config.density} "
          f"{dict(config.density_hparams)} on {n_k} candidates, {config.fit_epochs} epochs of "
          f"{config.batch_size}-row minibatches ({config.fit_epochs * (n_k // config.batch_size)} Adam steps), "
          f"as `chronogem explore --env maze` runs it. {args.rounds} timed steps per row after {args.warmup} "
          f"of warm-up; thread counts take turns within each round. Load average (1, 5, 15 min) before "
          f"{tuple(round(v, 2) for v in f['load_average_before'])}, after "
          f"{tuple(round(v, 2) for v in f['load_average_after'])}: the machine "
          f"is shared, so other jobs held cores too. {f['seconds']:.0f} s in all.\n\n"
          "- alternating: each fit follows the JAX step that branches the candidates, as in the explorer;\n"
          "- concurrent: a background thread keeps JAX computing maze steps of 2^17 points meanwhile.\n\n"
          + markdown_table(["setting", "torch threads", "median s / fit step", "min s", "max s"], rows)
          + f"\n`chronogem.cpu_threads.torch_cpu_threads({f['cpus']}, jax_on_cpu=True)` = {f['chosen_threads']}.\n")
    write_atomic(base + ".md", md)
    print(md)


def main() -> None:
    args = _parser().parse_args()

    import jax
    import torch

    import chronogem  # noqa: F401  (JAX memory setting before JAX starts)
    from chronogem.report import device_name
    from chronogem import envs
    from chronogem.explorer import env_defaults
    from chronogem.cpu_threads import available_cpus, torch_cpu_threads
    from chronogem.explorer import ExplorerConfig

    if jax.devices()[0].platform != "cpu":
        raise SystemExit("JAX must run on the CPU for this benchmark (JAX_PLATFORMS=cpu)")
    default_threads = torch.get_num_threads()
    counts = {f"{t}": t for t in args.threads} | {f"default ({default_threads})": default_threads}
    config = ExplorerConfig(**env_defaults("maze"))
    env = envs.make("maze")
    fit_step, pos = _fit_stepper(config, env)
    start_busy = _busy_jax(env, pos)
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    times = _time_all(fit_step, counts, args, start_busy)
    torch.set_num_threads(default_threads)
    cpus = available_cpus()
    facts = {"device": device_name(), "cpus": cpus, "torch_default_threads": default_threads,
             "chosen_threads": torch_cpu_threads(cpus, jax_on_cpu=True), "load_average_before": load_before,
             "seconds": time.perf_counter() - t_start, "load_average_after": os.getloadavg(),
             "torch": torch.__version__, "jax": jax.__version__}
    _report(args, config, facts, times, counts)


if __name__ == "__main__":
    main()
