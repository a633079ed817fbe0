"""benchmarks/gpu_batch.sh's c3po_long stage, chained on the CPU as it is on a GPU machine: each call trains
under a time limit (SIGINT, then a checkpoint with the replay), the next call resumes from the checkpoint
kept on the machine, and only metrics, curves, config and policy come back in the packed parts;
benchmarks/gpu_arms.sh's arms one after another and its stop; and benchmarks/gpu_carry.sh, which keeps the
tree that travels to the machine small."""

from __future__ import annotations

import csv
import io
import os
import subprocess
import tarfile
import time

import numpy as np
import pytest

from chronogem import dataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ("--num-envs 8 --episode-length 10 --batch-size 32 --hidden 32,32 --learning-starts 64 --buffer-size 2000 "
         "--updates-per-step 1 --num-train-goals 64 --num-eval-goals 16 --eval-eps 4,1 --success-window 16")


def _call(tmp_path, n: int, goals: str, seconds: int) -> dict[str, bytes]:
    out = tmp_path / f"out{n}"
    env = {**os.environ, "OUT": str(out), "LONG_DIR": str(tmp_path / "machine"), "LONG_NAME": "maze",
           "LONG_ENV": "maze", "LONG_GOALS": goals, "LONG_S": str(seconds), "LONG_EVAL": "400",
           "LONG_ARGS": SMALL, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(["bash", "benchmarks/gpu_batch.sh", "c3po_long"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=seconds + 120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    parts = sorted(p for p in os.listdir(out) if p.startswith("results.tgz.part"))
    blob = b"".join((out / p).read_bytes() for p in parts)
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
        return {m.name.lstrip("./"): tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def _steps(files: dict[str, bytes]) -> list[int]:
    rows = list(csv.DictReader(io.StringIO(files["long_maze/metrics.csv"].decode())))
    return [int(float(r["env_steps"])) for r in rows]


@pytest.mark.slow
@pytest.mark.skipif(os.name != "posix", reason="the stage is a bash script")
def test_long_run_resumes_across_calls_and_brings_back_only_small_files(tmp_path) -> None:
    goals = _maze_goals(str(tmp_path / "goals.npz"))
    first = _call(tmp_path, 1, goals, 25)
    assert {"long_maze/metrics.csv", "long_maze/policy.pt", "long_maze/config.json"} <= set(first)
    assert not any(name.endswith("checkpoint.pt") for name in first)  # it stays on the machine
    assert (tmp_path / "machine" / "maze" / "checkpoint.pt").exists()
    second = _call(tmp_path, 2, goals, 25)
    a, b = _steps(first), _steps(second)
    assert a and b[: len(a)] == a and b[-1] > a[-1]  # the second call continued the first's run


def _maze_goals(path: str) -> str:
    obs = np.random.default_rng(0).uniform(40, 60, size=(160, 2)).astype(np.float32)
    dataset.save_goals(path, env="maze", obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=0)
    return path


def _arms(tmp_path, *args: str, timeout: int = 240) -> str:
    env = {**os.environ, "OUT": str(tmp_path / "out"), "ARMS_DIR": str(tmp_path / "arms"), "OMP_NUM_THREADS": "1",
           "ARMS_ARGS": SMALL + " --eval-every 0 --log-every 64 --checkpoint-every 0"}
    proc = subprocess.run(["bash", "benchmarks/gpu_arms.sh", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


@pytest.mark.skipif(os.name != "posix", reason="the arms are a bash script")
def test_arms_run_one_after_another_and_stop_ends_every_one(tmp_path) -> None:
    """`b@a` starts once `a` has ended (its exit status in a.done); `stop` interrupts a running arm (its
    checkpoint written) and the arm waiting for it never starts; no arm process is left."""
    goals = _maze_goals(str(tmp_path / "goals.npz"))
    arms = tmp_path / "arms"
    _arms(tmp_path, "start", "200", f"a:maze:{goals}:--steps 256", f"b@a:maze:{goals}:--steps 256")
    assert (arms / "a.done").read_text().strip() == "0" and (arms / "b.done").read_text().strip() == "0"
    assert os.path.getmtime(arms / "b" / "config.json") >= os.path.getmtime(arms / "a.done")  # b began after a
    _arms(tmp_path, "start", "5", f"c:maze:{goals}:--steps 100000000", f"d@c:maze:{goals}:--steps 256")
    metrics = arms / "c" / "metrics.csv"
    for _ in range(240):  # c is training once it has logged a row
        if metrics.exists() and len(metrics.read_text().splitlines()) > 1:
            break
        time.sleep(0.5)
    _arms(tmp_path, "stop")
    assert (arms / "c" / "checkpoint.pt").exists() and not (arms / "d").exists() and not (arms / "c.done").exists()
    left = subprocess.run(["pgrep", "-f", str(arms)], capture_output=True, text=True).stdout
    assert not left.strip(), left


def test_gpu_carry_sets_results_aside_and_back(tmp_path) -> None:
    """benchmarks/gpu_carry.sh in a scratch repository: `aside` leaves only the kept results in the tree,
    `back` restores every file byte for byte."""
    repo = tmp_path / "repo"
    (repo / "benchmarks" / "results" / "run").mkdir(parents=True)
    script = open(os.path.join(ROOT, "benchmarks", "gpu_carry.sh")).read()
    (repo / "benchmarks" / "gpu_carry.sh").write_text(script)
    files = {"benchmarks/results/keep.npz": b"k", "benchmarks/results/big.npz": b"b" * 1000,
             "benchmarks/results/run/policy.pt": b"p"}
    for name, data in files.items():
        (repo / name).write_bytes(data)
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True)
    subprocess.run(git + ["add", "-A"], cwd=repo, check=True)
    subprocess.run(git + ["commit", "-qm", "x"], cwd=repo, check=True)
    env = {**os.environ, "ASIDE": str(tmp_path / "aside")}

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", "benchmarks/gpu_carry.sh", *args], cwd=repo, env=env, capture_output=True,
                              text=True)

    assert run("aside", "benchmarks/results/keep.npz").returncode == 0
    assert (repo / "benchmarks/results/keep.npz").exists() and not (repo / "benchmarks/results/big.npz").exists()
    assert not (repo / "benchmarks/results/run/policy.pt").exists()
    assert run("aside").returncode == 2  # already aside: refuse rather than mix two sets of files
    assert run("back").returncode == 0
    assert {n: (repo / n).read_bytes() for n in files} == files
    status = subprocess.run(["git", "status", "--short"], cwd=repo, capture_output=True, text=True).stdout
    assert status == ""
