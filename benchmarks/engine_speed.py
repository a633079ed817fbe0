"""The bodies' two engines, MJX and MuJoCo C, side by side in one run on this machine, with the device.

    python benchmarks/engine_speed.py --out benchmarks/results/engine_speed_cpu         # every part
    python benchmarks/engine_speed.py --parts step --bodies hopper --sizes 64 --out /tmp/e   # a smoke test

Parts (``--parts``), every measurement in a fresh process, compilation never counted in a time:

- ``step``: ``env.step`` per body at each batch size (``--sizes``): MJX jitted with the batch split over the
  host's devices by ``envs.batch_placement`` (as the collectors split it), and for ant on one device too;
  MuJoCo C on its threads (one per CPU; and one thread at the first size). One env step is the env's
  ``n_substeps`` physics steps with the control held. The compile time (first call) is recorded; a process
  that gives no result within ``--timeout`` seconds is a row that says so.
- ``c3po``: the C3PO CPU recipe's training iteration (512 envs, 2 x 256, batch 256, 4 updates per step;
  ``benchmarks/c3po_cpu_speed.py``'s worker) on hopper, walker2d and ant, on each engine (MuJoCo C on every
  CPU and on one thread), every variant ``--alternations`` times in turn; the medians compare.
- ``explore``: ChronoGEM at N = 1024, K = 4, T = 128 (``benchmarks/explore_scale.py``, the CPU comparison's
  density: NSF 4 x 64 from zuko, lr 1e-3, minibatch 256) on hopper and ant: wall time and the per-step
  split into simulation, density fit, scoring and resampling.

Writes OUT/engine_speed.json, .md and .png (env steps per second of the step part), and each part's own
files under OUT/c3po/ and OUT/explore/.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

ENGINES = ("mjx", "mujoco")
RECIPE = "envs=512,ups=4,jax=2,torch=1"  # the CPU recipe (c3po.CPU_DEFAULTS) in c3po_cpu_speed's variant form
EXPLORE_SET = ['density_hparams=(("hidden_features",64),("num_layers",4),("backend","zuko"))', "lr=0.001",
               "batch_size=256"]


def step_worker(body: str, engine: str, num: int, devices: int, threads: int, reps: int) -> dict[str, Any]:
    """One body on one engine at batch ``num``: compile (first call) and the median of ``reps`` steps."""
    import jax
    import numpy as np

    import chronogem  # noqa: F401  (JAX's host devices first)
    from chronogem.report import device_name
    from chronogem import envs

    overrides = {"engine": engine} | ({"engine_threads": threads} if engine == "mujoco" else {})
    env = envs.make(body, **overrides)
    host = jax.devices()[:devices] if env.splits_batch else jax.devices()[:1]
    placement = envs.batch_placement(num, host)
    state = jax.device_put(jax.jit(env.reset, static_argnums=1)(jax.random.key(0), num), placement)
    action = jax.device_put(envs.uniform_actions(env, jax.random.key(1), num), placement)
    step = jax.jit(env.step)
    t0 = time.perf_counter()
    state = jax.block_until_ready(step(state, action))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        state = jax.block_until_ready(step(state, action))
        times.append(time.perf_counter() - t0)
    ms = 1e3 * float(np.median(times))
    return {"part": "step", "env": body, "engine": env.engine, "num": num, "devices": len(placement.device_set),
            "threads": threads if engine == "mujoco" else None, "n_substeps": env.n_substeps,
            "first_call_s": compile_s, "step_ms": ms, "env_steps_per_s": num / (ms / 1e3),
            "finite": bool(np.isfinite(np.asarray(state.obs)).all()), "device": device_name()}


def _subprocess(cmd: list[str], timeout: float, env: dict | None = None) -> tuple[int | None, str]:
    """(exit status or None on timeout, the output's last lines)."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return None, ""
    tail = [line for line in (proc.stdout + proc.stderr).strip().splitlines() if line.strip()][-3:]
    return proc.returncode, " | ".join(tail)[-500:]


def run_steps(args: argparse.Namespace) -> list[dict[str, Any]]:
    from chronogem.cpu_threads import available_cpus

    cpus = available_cpus()
    jobs = []
    for body in args.bodies:
        for num in args.sizes:
            jobs.append((body, "mjx", num, cpus, 0))
            if body == "ant":
                jobs.append((body, "mjx", num, 1, 0))  # the sharded ant compile is the slow one here
            jobs.append((body, "mujoco", num, 1, cpus))
            if num == args.sizes[0] and cpus > 1:
                jobs.append((body, "mujoco", num, 1, 1))
    rows = []
    for body, engine, num, devices, threads in jobs:
        path = os.path.join(args.out, "parts", f"step_{body}_{engine}_{num}_d{devices}_t{threads}.json")
        cmd = [sys.executable, os.path.abspath(__file__), "--step-worker", f"{body}:{engine}:{num}:{devices}:{threads}",
               "--json", path, "--reps", str(args.reps)]
        t0 = time.perf_counter()
        code, tail = _subprocess(cmd, args.timeout, {**os.environ, "CHRONOGEM_JAX_CACHE": "off"})
        row = {"part": "step", "env": body, "engine": engine, "num": num, "devices": devices,
               "threads": threads or None}
        if code is None:
            row["error"] = f"no result within {args.timeout:.0f} s (compiling)"
        elif code or not os.path.exists(path):
            row["error"] = f"exit {code}: {tail}"
        else:
            row = json.load(open(path))
        row["process_s"] = time.perf_counter() - t0
        print(f"step {body} {engine} N={num} devices={devices} threads={threads}: "
              + (f"{row['step_ms']:.1f} ms, {row['env_steps_per_s']:.0f} env steps/s (first call {row['first_call_s']:.1f} s)"
                 if "step_ms" in row else row["error"]), flush=True)
        rows.append(row)
    return rows


def run_c3po(args: argparse.Namespace) -> list[dict[str, Any]]:
    # Alternated (--alternations rounds of every variant): this shared CPU's speed drifts by 20% and more
    # between minutes. MuJoCo C also with one thread: torch's updates take the other core meanwhile.
    # Ant's MJX on one JAX device: sharded over two, its step did not compile within 300 s (the step part).
    one = [f"{RECIPE},env={body},engine={engine}" + (",jax=1" if (body, engine) == ("ant", "mjx") else "")
           for body in args.c3po_bodies for engine in ENGINES]
    one += [f"{RECIPE},env={body},engine=mujoco,engine_threads=1" for body in args.c3po_bodies]
    variants = one * args.alternations
    out = os.path.join(args.out, "c3po")
    cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "c3po_cpu_speed.py"), "--variants", *variants,
           "--iters", str(args.iters), "--variant-timeout", str(args.c3po_timeout), "--out", out]
    code, tail = _subprocess(cmd, args.c3po_timeout * len(variants) + 600)
    path = os.path.join(out, "c3po_cpu_speed.json")
    if not os.path.exists(path):
        return [{"part": "c3po", "error": f"exit {code}: {tail}"}]
    return [{"part": "c3po", **r} for r in json.load(open(path))["rows"]]


def run_explore(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    out = os.path.join(args.out, "explore")
    for body in args.explore_bodies:
        for engine in ENGINES:
            tag = f"cpu_N{args.explore_n}_{engine}"
            cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "explore_scale.py"), "--env", body,
                   "--num-states", str(args.explore_n), "--raw-steps", "0", "--env-overrides", f"engine={engine}",
                   "--set", *EXPLORE_SET, "--tag", tag, "--out", out]
            t0 = time.perf_counter()
            code, tail = _subprocess(cmd, args.explore_timeout)
            path = os.path.join(out, f"explore_scale_{body}_{tag}.json")
            if code == 0 and os.path.exists(path):
                saved = json.load(open(path))
                row = {"part": "explore", "env": body, "engine": saved["engine"], "num_states": args.explore_n,
                       "wall_s": saved["wall_s"], **saved["per_step_mean_after_step_1"],
                       "entropy_estimate_last": saved["entropy_estimate_last"], "device": saved["device"]}
            else:
                row = {"part": "explore", "env": body, "engine": engine, "num_states": args.explore_n,
                       "error": f"no result within {args.explore_timeout:.0f} s" if code is None else f"exit {code}: {tail}"}
            row["process_s"] = time.perf_counter() - t0
            print(f"explore {body} {engine}: " + (f"{row['wall_s']:.0f} s" if "wall_s" in row else row["error"]),
                  flush=True)
            rows.append(row)
    return rows


def _ratio(rows: list[dict[str, Any]], key: str, match: tuple[str, ...], lower_is_better: bool) -> list[dict]:
    """Per group of ``match`` keys, how many times faster MuJoCo C is than MJX by ``key``. Step rows compare
    each engine on the whole machine as far as it ran there: MJX on the most devices that gave a result
    (ant's and humanoid's sharded steps did not compile in time: one device), MuJoCo C on the most threads."""
    ok = [r for r in rows if r.get(key) is not None and "error" not in r]
    spread = lambda r: (r.get("devices") if r["engine"] == "mjx" else r.get("threads")) or 0  # noqa: E731
    groups: dict[tuple, dict[str, dict[str, Any]]] = {}
    for r in ok:
        group = groups.setdefault(tuple(r.get(k) for k in match), {})
        if r["engine"] not in group or (r.get("part") == "step" and spread(r) > spread(group[r["engine"]])):
            group[r["engine"]] = r
    out = []
    for g, by in groups.items():
        if set(by) == set(ENGINES):
            mjx, c = by["mjx"][key], by["mujoco"][key]
            out.append({**dict(zip(match, g)), "mjx": mjx, "mujoco": c, "mjx_devices": by["mjx"].get("devices"),
                        "x_faster_on_mujoco_c": mjx / c if lower_is_better else c / mjx})
    return out


def _medians(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per env and MuJoCo C thread count, the median iteration speed of each engine over the alternations."""
    import statistics

    ok = [r for r in rows if r.get("env_steps_per_s") and "error" not in r]
    out = []
    for env in sorted({r["env"] for r in ok}):
        mjx = [r["env_steps_per_s"] for r in ok if r["env"] == env and r["engine"] == "mjx"]
        for threads in sorted({r.get("engine_threads", "0") for r in ok if r["env"] == env and r["engine"] == "mujoco"}):
            c = [r["env_steps_per_s"] for r in ok if r["env"] == env and r["engine"] == "mujoco"
                 and r.get("engine_threads", "0") == threads]
            if mjx and c:
                out.append({"env": env, "engine_threads": threads if threads != "0" else "all",
                            "mjx": statistics.median(mjx), "mujoco": statistics.median(c), "runs": f"{len(mjx)} / {len(c)}"})
    return out


def report(rows: list[dict[str, Any]], out: str, load: tuple) -> None:
    from chronogem.files import write_text as write_atomic, write_json
    from chronogem.report import device_name, markdown_table
    from chronogem.plots import bar_chart

    device = device_name()
    write_json(os.path.join(out, "engine_speed.json"), {"device": device, "rows": rows, "load_before": load[0],
                                                        "load_after": load[1], "date": time.strftime("%Y-%m-%d")}, sort_keys=True)
    md = [f"# MJX and MuJoCo C side by side: {device}, {time.strftime('%Y-%m-%d')}\n",
          f"Every row a fresh process. Load average (1, 5, 15 min) before {load[0]}, after {load[1]}.\n"]
    steps = [r for r in rows if r.get("part") == "step"]
    if steps:
        md += ["## env.step\n", markdown_table(
            ["env", "engine", "envs", "JAX devices", "C threads", "first call s (compile)", "ms / env step",
             "env steps/s", "error"],
            [[r["env"], r["engine"], r["num"], r.get("devices", ""), r.get("threads") or "", r.get("first_call_s", ""),
              r.get("step_ms", ""), r.get("env_steps_per_s", ""), r.get("error", "")] for r in steps])]
        ratios = _ratio(steps, "step_ms", ("env", "num"), True)
        md += ["MJX on the most JAX devices that gave a result over MuJoCo C on every thread (ms per env step):\n",
               markdown_table(["env", "envs", "MJX devices", "MJX ms", "MuJoCo C ms", "x faster on MuJoCo C"],
                              [[r["env"], r["num"], r["mjx_devices"], r["mjx"], r["mujoco"], r["x_faster_on_mujoco_c"]]
                               for r in ratios])]
    c3po = [r for r in rows if r.get("part") == "c3po"]
    if c3po:
        md += ["## The C3PO CPU recipe's iteration (512 envs, 2 x 256, batch 256, 4 updates a step)\n", markdown_table(
            ["env", "engine", "C threads", "iteration env steps/s", "updates/s", "ms / iteration", "env step ms",
             "collect ms", "updates ms", "error"],
            [[r.get("env", ""), r.get("engine", ""), r.get("engine_threads", ""), r.get("env_steps_per_s", ""),
              r.get("updates_per_s", ""),
              r.get("iteration_ms", ""), r.get("env_step_ms", ""), r.get("collect_ms", ""), r.get("updates_ms", ""),
              r.get("error", "")] for r in c3po])]
        md += ["Medians over the alternations; MuJoCo C's iteration speed over MJX's:\n", markdown_table(
            ["env", "C threads", "MJX env steps/s", "MuJoCo C env steps/s", "x faster on MuJoCo C", "runs"],
            [[r["env"], r["engine_threads"], r["mjx"], r["mujoco"], r["mujoco"] / r["mjx"], r["runs"]]
             for r in _medians(c3po)])]
    explore = [r for r in rows if r.get("part") == "explore"]
    if explore:
        md += ["## ChronoGEM, N = 1024, K = 4, T = 128 (seconds; per step: the mean over steps 2..T)\n", markdown_table(
            ["env", "engine", "wall s", "sim / step", "fit / step", "score / step", "resample / step",
             "entropy estimate (last)", "error"],
            [[r["env"], r["engine"], r.get("wall_s", ""), r.get("sim_s", ""), r.get("fit_s", ""), r.get("score_s", ""),
              r.get("resample_s", ""), r.get("entropy_estimate_last", ""), r.get("error", "")] for r in explore])]
        md += ["MJX's wall time over MuJoCo C's:\n", markdown_table(
            ["env", "MJX wall s", "MuJoCo C wall s", "x faster on MuJoCo C"],
            [[r["env"], r["mjx"], r["mujoco"], r["x_faster_on_mujoco_c"]]
             for r in _ratio(explore, "wall_s", ("env",), True)])]
    write_atomic(os.path.join(out, "engine_speed.md"), "\n".join(md))
    done = [r for r in steps if r.get("env_steps_per_s")]
    if done:
        bar_chart(os.path.join(out, "engine_speed.png"),
                  [f"{r['env']}\n{r['engine']}\n{r['num']}" + (f"\n{r['threads']} thr" if r.get("threads") else
                                                               f"\n{r.get('devices')} dev") for r in done],
                  [r["env_steps_per_s"] for r in done], ylabel="env steps / s", title=f"env.step, {device}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", nargs="+", default=["step", "c3po", "explore"], choices=["step", "c3po", "explore"])
    p.add_argument("--bodies", nargs="+", default=["hopper", "walker2d", "halfcheetah", "ant", "humanoid"])
    p.add_argument("--sizes", nargs="+", type=int, default=[512, 4096], help="batch sizes of the step part")
    p.add_argument("--reps", type=int, default=10, help="timed steps per step row (their median is reported)")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds a step row's process may take")
    p.add_argument("--c3po-bodies", nargs="+", default=["hopper", "walker2d", "ant"])
    p.add_argument("--iters", type=int, default=10, help="timed iterations per C3PO measurement")
    p.add_argument("--c3po-timeout", type=float, default=600.0, help="seconds a C3PO row's process may take")
    p.add_argument("--alternations", type=int, default=2, help="rounds of every C3PO variant, alternated")
    p.add_argument("--explore-bodies", nargs="+", default=["hopper", "ant"])
    p.add_argument("--explore-n", type=int, default=1024)
    p.add_argument("--explore-timeout", type=float, default=1800.0)
    p.add_argument("--out", default="benchmarks/results/engine_speed_cpu")
    p.add_argument("--rows-from", nargs="+", default=None, metavar="JSON",
                   help="write the report from these files' rows instead of measuring (engine_speed.json, or a "
                        "c3po_cpu_speed.json whose rows join the C3PO part: more alternations of a later call)")
    p.add_argument("--step-worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--json", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.step_worker:
        from chronogem.files import write_json

        body, engine, num, devices, threads = args.step_worker.split(":")
        write_json(args.json, step_worker(body, engine, int(num), int(devices), int(threads), args.reps), sort_keys=True)
        return
    if args.rows_from:
        rows, loads = [], []
        for path in args.rows_from:
            saved = json.load(open(path))
            part = None if "c3po_cpu_speed" not in os.path.basename(path) else "c3po"
            rows += [r if part is None else {"part": part, **r} for r in saved["rows"]]
            loads.append((tuple(saved.get("load_before", ())), tuple(saved.get("load_after", ()))))
        os.makedirs(args.out, exist_ok=True)
        report(rows, args.out, (loads[0][0], loads[-1][1]))
        print(open(os.path.join(args.out, "engine_speed.md")).read())
        return
    os.makedirs(os.path.join(args.out, "parts"), exist_ok=True)
    load0, rows = os.getloadavg(), []
    for part, fn in (("step", run_steps), ("c3po", run_c3po), ("explore", run_explore)):
        if part in args.parts:
            rows += fn(args)
            report(rows, args.out, (load0, os.getloadavg()))  # after every part: a cut run keeps what it has
    print(open(os.path.join(args.out, "engine_speed.md")).read())


if __name__ == "__main__":
    main()
