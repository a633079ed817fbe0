"""Faults: `chronogem explore` runs killed with SIGKILL at random moments, during the steps and during the
final writes, into a folder holding a complete earlier run, leave that folder holding one complete run, the
earlier or the new one, never a mix; the next run leaves no staging folder or temporary file behind."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

from chronogem import dataset
from chronogem.files import complete_run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _command(out: str, seed: int, overwrite: bool) -> list[str]:
    return [sys.executable, "-m", "chronogem.cli", "explore", "--env", "maze", "--num-states", "64", "--branching", "2",
            "--horizon", "30", "--density-hparams", "hidden_features=16,num_layers=2", "--batch-size", "64",
            "--seed", str(seed), "--out", out, "--no-progress", "--log-every", "0"] + (["--overwrite"] if overwrite else [])


def _run_seed(out: str) -> int:
    """The seed of the run in ``out``, from its goal set; the folder must hold one complete run."""
    assert complete_run(out), sorted(os.listdir(out)) if os.path.isdir(out) else "no folder"
    return int(dataset.load_goals(os.path.join(out, "goals.npz"), env="maze").meta["seed"])


def _leftovers(out: str) -> list[str]:
    parent = os.path.dirname(out)
    inside = [f for f in os.listdir(out) if f.startswith(".")]
    beside = [f for f in os.listdir(parent) if f != os.path.basename(out)]
    return inside + beside


def test_killed_runs_leave_one_complete_run(tmp_path) -> None:
    out = str(tmp_path / "runs" / "explore")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    subprocess.run(_command(out, 0, False), cwd=ROOT, env=env, check=True, capture_output=True)
    full = time.perf_counter() - t0
    assert _run_seed(out) == 0
    refused = subprocess.run(_command(out, 9, False), cwd=ROOT, env=env, capture_output=True, text=True)
    assert refused.returncode == 2 and "already holds a run" in refused.stderr and _run_seed(out) == 0

    rng = random.Random(0)
    # From the steps (half-way) to the final writes and the swap (the last tenths of a run's time).
    fractions = [0.5, rng.uniform(0.8, 0.95), rng.uniform(0.95, 1.05), rng.uniform(1.0, 1.1)]
    current = 0
    for seed, fraction in enumerate(fractions, start=1):
        proc = subprocess.Popen(_command(out, seed, True), cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(fraction * full)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        found = _run_seed(out)
        assert found in (current, seed), (found, current, seed)
        current = found
    subprocess.run(_command(out, 99, True), cwd=ROOT, env=env, check=True, capture_output=True)
    assert _run_seed(out) == 99
    assert _leftovers(out) == []
