"""The main job (`chronogem explore`: ChronoGEM on the maze, N = 2048, K = 4, T = 1000) timed with its
settings before and after a candidate CPU speed-up, one after the other in one call, on the same machine:

    python benchmarks/explore_main_job_speed.py --out benchmarks/results/explore_main_job_speed_cpu

- before: the maze's defaults, nflows' NSF (32 x 3) run eagerly;
- after: the candidate, zuko's NSF of the same size with the fit step and the scoring compiled by
  ``torch.compile`` on the CPU too (``ExplorerConfig.compile_density``). The maze's defaults take it only
  once this measures it faster with room shares no worse.

Each run's wall time, its fit, scoring and simulation seconds, and its final room shares (the share of the
N states in each room) are written to OUT/explore_main_job_speed.json and .md; the runs' own folders
(goals, heatmap, summary) go to OUT/runs. A run's compilation counts in its
wall time (the first call on a machine; torch's and JAX's caches make later calls faster).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

VARIANTS = {
    "before": ["--density-hparams", "hidden_features=32,num_layers=3,backend=nflows", "--no-compile-density"],
    "after": ["--density-hparams", "hidden_features=32,num_layers=3,backend=zuko", "--compile-density"],
}


def run(name: str, extra: list[str], out: str) -> dict:
    folder = os.path.join(out, "runs", name)
    shutil.rmtree(folder, ignore_errors=True)
    cmd = [sys.executable, "-m", "chronogem.cli", "explore", "--no-progress", "--no-ancestry", "--log-every", "0",
           "--out", folder, *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        return {"variant": name, "command": " ".join(cmd[2:]), "error": proc.stderr.strip().splitlines()[-1:]}
    summary = json.load(open(os.path.join(folder, "summary.json")))
    return {"variant": name, "command": " ".join(cmd[2:]), "process_wall_s": wall, **summary}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="benchmarks/results/explore_main_job_speed_cpu")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = p.parse_args()
    from benchmarks.common import device_name, markdown_table, write_atomic, write_json

    os.makedirs(args.out, exist_ok=True)
    load = [os.getloadavg()]
    rows = []
    for name in args.variants:
        rows.append(run(name, VARIANTS[name], args.out))
        load.append(os.getloadavg())
        print(json.dumps({k: rows[-1].get(k) for k in ("variant", "wall_s", "fit_s", "score_s", "room_shares",
                                                        "error")}), flush=True)
    write_json(os.path.join(args.out, "explore_main_job_speed.json"),
               {"device": device_name(), "date": time.strftime("%Y-%m-%d"), "load_average": load, "rows": rows})
    rooms = sorted({r for row in rows for r in (row.get("room_shares") or {})})
    header = ["settings", "wall s", "fit s", "score s", "simulation s", *[f"share {r}" for r in rooms], "x faster"]
    base = next((r["wall_s"] for r in rows if r["variant"] == "before" and "wall_s" in r), None)
    table = [[r["variant"], r.get("wall_s"), r.get("fit_s"), r.get("score_s"), r.get("sim_s"),
              *[(r.get("room_shares") or {}).get(x) for x in rooms],
              base / r["wall_s"] if base and r.get("wall_s") else ""] for r in rows]
    write_atomic(os.path.join(args.out, "explore_main_job_speed.md"),
                 f"# The main job before and after: {device_name()}, {time.strftime('%Y-%m-%d')}\n\n"
                 f"`chronogem explore` (the maze, N = 2048, K = 4, T = 1000), run after run in one call. Load average "
                 f"(1, 5, 15 min) before each run and after the last: {load}.\n\n" + markdown_table(header, table)
                 + "\n" + "\n".join(f"- {r['variant']}: `{r['command']}`" for r in rows) + "\n")
    print(open(os.path.join(args.out, "explore_main_job_speed.md")).read())


if __name__ == "__main__":
    main()
