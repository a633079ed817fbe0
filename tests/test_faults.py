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

import pytest

from chronogem import dataset
from chronogem.files import complete_run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _command(out: str, seed: int, overwrite: bool) -> list[str]:
    return [sys.executable, "-m", "chronogem.cli", "explore", "--env", "maze", "--num-states", "64", "--branching", "2",
            "--horizon", "30", "--density", "nsf", "--density-hparams", "hidden_features=16,num_layers=2",
            "--batch-size", "64", "--no-compile-density",
            "--seed", str(seed), "--out", out, "--no-progress", "--log-every", "0"] + (
                ["--overwrite"] if overwrite else [])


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
    # One kill during the steps or the final writes, one about the swap (the last tenths of a run's time).
    fractions = [rng.uniform(0.5, 1.0), rng.uniform(1.0, 1.1)]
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


# -- c3po train, c3po evaluate and chronogem compare, killed ----------------------------------------------------
def _maze_goals(path: str) -> str:
    import numpy as np

    rng = np.random.default_rng(0)
    obs = (np.asarray([50.0, 0.0]) + rng.uniform(-8, 8, (96, 2))).astype(np.float32)
    dataset.save_goals(path, env="maze", obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=0)
    return path


TRAIN_SIZES = ["--num-envs", "8", "--episode-length", "10", "--batch-size", "32", "--hidden", "16,16",
               "--learning-starts", "32", "--buffer-size", "800", "--updates-per-step", "1", "--num-train-goals",
               "64", "--num-eval-goals", "16", "--eval-every", "0", "--log-every", "40", "--checkpoint-every", "40",
               "--no-tensorboard", "--no-progress"]


def _train(goals: str, out: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "c3po.cli", "train", "--env", "maze", "--goals", goals, "--out", out, "--steps",
            "960", *TRAIN_SIZES, *extra]


def _killed(cmd: list[str], env: dict, after: float | None = None, when: str | None = None, then: float = 0.0) -> None:
    """Run ``cmd`` and SIGKILL it ``after`` seconds in, or ``then`` seconds after the file ``when`` appears."""
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.perf_counter()
    while proc.poll() is None and time.perf_counter() - t0 < 300:
        if (after is not None and time.perf_counter() - t0 >= after) or (when is not None and os.path.exists(when)):
            break
        time.sleep(0.02)
    time.sleep(then)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_killed_c3po_training_resumes_to_the_straight_runs_end(tmp_path) -> None:
    """`c3po train` killed during its steps and checkpoint writes (one every 40 steps) leaves a folder that a
    resume continues: a readable checkpoint and a policy of that checkpoint or the one before; the resumed
    run ends where a straight one does, its policy the checkpoint's, with no temporary file left."""
    import c3po
    from c3po.policy import policy_env_steps

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    goals = _maze_goals(str(tmp_path / "goals.npz"))
    straight = str(tmp_path / "straight")
    subprocess.run(_train(goals, straight), cwd=ROOT, env=env, check=True, capture_output=True)
    out = str(tmp_path / "killed")
    # Killed between checkpoints: a random moment after the first one (a checkpoint every 5 iterations).
    _killed(_train(goals, out), env, when=os.path.join(out, "checkpoint.pt"), then=random.Random(1).uniform(0.2, 0.6))
    steps = c3po.load_checkpoint(os.path.join(out, "checkpoint.pt"))["loop"]["env_steps"]
    policy_steps = policy_env_steps(os.path.join(out, "policy.pt"))
    assert 0 < steps <= 960 and policy_steps in (steps, steps - 40)
    if policy_steps != steps:  # the kill came between the two renames: no reader takes that policy
        with pytest.raises(ValueError, match="does not belong to the checkpoint beside it"):
            c3po.load_policy(out)
    subprocess.run(_train(goals, out, "--resume"), cwd=ROOT, env=env, check=True, capture_output=True)
    assert sorted(os.listdir(out)) == sorted(os.listdir(straight))
    assert c3po.load_policy(out).meta["env_steps"] == c3po.load_policy(straight).meta["env_steps"] == 960


def test_killed_evaluation_and_comparison_leave_whole_files(tmp_path) -> None:
    """`c3po evaluate` killed mid-way leaves its --out holding the earlier complete evaluation (staged,
    then moved in whole); `chronogem compare` (the random walk, two seeds: the same files as every method)
    killed once its first goal set is written leaves only whole files, and its next call completes the
    comparison with nothing torn or temporary left."""
    import c3po

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    goals = _maze_goals(str(tmp_path / "goals.npz"))
    policy = str(tmp_path / "policy")
    tiny = c3po.c3po_config(total_env_steps=64, num_envs=8, episode_length=10, batch_size=16, hidden=(8,),
                           learning_starts=16, buffer_size=64, num_train_goals=64, num_eval_goals=16, eval_every=0,
                           log_every=64, checkpoint_every=0, tensorboard=False)
    c3po.Trainer("maze", goals, policy, tiny).run(progress=False)
    out = str(tmp_path / "eval")
    evaluate = [sys.executable, "-m", "c3po.cli", "evaluate", "--env", "maze", "--policies", f"p={policy}",
                "--eval-goals", f"g={goals}", "--seeds", "2", "--entropies", "g=1.0", "--out", out]
    t0 = time.perf_counter()
    subprocess.run(evaluate, cwd=ROOT, env=env, check=True, capture_output=True)
    full = time.perf_counter() - t0
    first = sorted(os.listdir(out))
    assert complete_run(out) and "table.md" in first
    _killed([*evaluate, "--overwrite"], env, after=0.8 * full)
    assert complete_run(out) and sorted(os.listdir(out)) == first
    subprocess.run([*evaluate, "--overwrite"], cwd=ROOT, env=env, check=True, capture_output=True)
    assert complete_run(out) and [f for f in os.listdir(tmp_path) if f.startswith(".")] == []  # no staging left

    comparison = str(tmp_path / "compare")
    compare_cmd = [sys.executable, "-m", "chronogem.cli", "compare", "--env", "maze", "--methods", "random",
                   "--seeds", "2", "--num-states", "64", "--branching", "2", "--horizon", "20", "--entropy-epochs", "1",
                   "--no-progress", "--out", comparison]
    _killed(compare_cmd, env, when=os.path.join(comparison, "goals", "random_seed0.npz"))
    for name in os.listdir(os.path.join(comparison, "goals")):
        if name.endswith(".npz"):
            dataset.load_goals(os.path.join(comparison, "goals", name), env="maze")  # whole
    done = subprocess.run(compare_cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert os.path.exists(os.path.join(comparison, "table.md"))
    for folder in (comparison, os.path.join(comparison, "goals"), os.path.join(comparison, "metrics")):
        assert [f for f in os.listdir(folder) if f.startswith(".")] == [], folder
