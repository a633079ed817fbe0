"""What the command-line tools' persistent JAX compilation cache saves: the same small `chronogem explore`
run twice in fresh processes, first with an empty cache folder (cold), then with the one it filled (warm),
and a third time with the cache off; wall seconds of each, as the user sees them (imports included).

    python benchmarks/compile_cache.py --out benchmarks/results --tag cpu
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


from chronogem.files import write_text as write_atomic
from chronogem.report import device_name


def run(env_name: str, cache: str, out: str) -> float:
    cmd = [sys.executable, "-m", "chronogem.cli", "explore", "--env", env_name, "--num-states", "64",
           "--horizon", "3", "--density-hparams", "hidden_features=16,num_layers=2,backend=zuko",
           "--no-progress", "--log-every", "0", "--out", out]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "CHRONOGEM_JAX_CACHE": cache})
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--tag", default="cpu")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        cache, runs = os.path.join(tmp, "cache"), os.path.join(tmp, "run")
        times = {"cold": run(args.env, cache, runs), "warm": run(args.env, cache, runs),
                 "off": run(args.env, "off", runs)}
    device = device_name()
    result = {"env": args.env, "device": device, "wall_s": times, "warm_over_cold": times["warm"] / times["cold"]}
    stem = os.path.join(args.out, f"compile_cache_{args.tag}")
    write_atomic(stem + ".json", json.dumps(result, indent=2) + "\n")
    text = (f"# Persistent JAX compilation cache: `chronogem explore --env {args.env}` (N = 64, T = 3)\n\n"
            f"Device: **{device}**. Wall seconds of one process each, imports included.\n\n"
            "| cache | wall s |\n|---|---|\n" + "".join(f"| {k} | {v:.1f} |\n" for k, v in times.items()) +
            f"\nWarm / cold: {result['warm_over_cold']:.2f}.\n")
    write_atomic(stem + ".md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
