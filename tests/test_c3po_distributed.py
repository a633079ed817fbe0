"""C3PO over W processes (gloo on 127.0.0.1, W = 2 and 3): the data-parallel SAC update is the update of
the concatenated batch, the normaliser and the curriculum are global, a distributed maze run keeps
identical learners on every rank through an anneal, stops where any rank asks, resumes exactly on the
same W and continues on another; `c3po train` runs unchanged under torchrun.

One spawn per W runs every check; each process writes what it found to a JSON file the tests read."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from c3po.config import c3po_config
from chronogem import dataset

from gloo_ranks import free_port, run_ranks  # tests/gloo_ranks.py

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

SEED = 3
# Global sizes divisible by 2 and 3; a tolerant eps (every goal within sqrt(150) of the start) and a short
# success window, so eps anneals within the run; a replay smaller than the run, so its rings wrap; and
# evaluations and checkpoints during the run.
CFG = c3po_config(total_env_steps=480, num_envs=12, episode_length=10, batch_size=24, gamma=0.9, lr=1e-3,
                 hidden=(16, 16), init_alpha=0.1, learning_starts=48, buffer_size=240, updates_per_step=1.0,
                 initial_eps=150.0, success_window=16, num_train_goals=64, num_eval_goals=16, eval_every=240,
                 eval_eps=(4.0,), log_every=120, checkpoint_every=120, reward_scale=0.01, tensorboard=False, seed=SEED)
STOP_AT = 240


def _goal_file(path: str, n: int = 96) -> str:
    from chronogem.envs.maze import DEFAULT_START

    rng = np.random.default_rng(0)
    obs = (np.asarray(DEFAULT_START) + rng.uniform(-8, 8, size=(n, 2))).astype(np.float32)
    dataset.save_goals(path, env="maze", obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=0)
    return path


def _row_noise(t: torch.Tensor) -> torch.Tensor:
    """Stand-in for the actor's Gaussian noise that depends only on each row's own values, so that a row
    gets the same noise in a local batch as in the concatenated one."""
    return torch.sin(97.0 * t.detach() + 1.0)


def _check_sac(dist) -> dict:
    """Updates with the gradients averaged over processes, each on its slice of a batch, equal updates on
    the whole batch in one process; the normaliser merged over processes equals the one-process merge."""
    from chronogem.agents import SAC, SACConfig
    from chronogem.distributed import parameters_agree

    per, obs_dim, act_dim = 16, 4, 2
    cfg = SACConfig(hidden=(16, 16), lr=1e-2, batch_size=per * dist.world)
    low, high = -np.ones(act_dim, np.float32), np.ones(act_dim, np.float32)
    torch.manual_seed(SEED)
    ref = SAC(obs_dim, act_dim, low, high, cfg)
    torch.manual_seed(SEED)
    par = SAC(obs_dim, act_dim, low, high, cfg, grad_mean=dist.mean)
    g = torch.Generator().manual_seed(SEED)
    mine = slice(dist.rank * per, (dist.rank + 1) * per)
    randn_like, torch.randn_like = torch.randn_like, _row_noise
    try:
        for _ in range(3):
            n = per * dist.world
            batch = {"obs": torch.randn(n, obs_dim, generator=g), "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
                     "reward": torch.randn(n, generator=g), "next_obs": torch.randn(n, obs_dim, generator=g),
                     "terminated": torch.rand(n, generator=g) < 0.2}
            for sac in (ref, par):
                sac.obs_norm.update(batch["obs"][mine] if sac is par else batch["obs"],
                                    reduce=dist.sum if sac is par else None)
            ref.update(batch)
            par.update({k: v[mine] for k, v in batch.items()})
    finally:
        torch.randn_like = randn_like
    nets = ("actor", "critic", "target_critic", "obs_norm")
    diff = max(float((a - b).abs().max()) for name in nets
               for a, b in zip(getattr(ref, name).state_dict().values(), getattr(par, name).state_dict().values()))
    diff = max(diff, float((ref.log_alpha - par.log_alpha).detach().abs()))
    moved = float((ref.actor.net[0].weight - SAC(obs_dim, act_dim, low, high, cfg).actor.net[0].weight).abs().max())
    return {"max_diff": diff, "agree": parameters_agree(torch.nn.ModuleList([par.actor, par.critic]), dist),
            "moved": moved}


def _check_curriculum(dist) -> dict:
    """The curriculum fed every process's episodes anneals exactly as one fed them all."""
    from c3po.curriculum import Curriculum

    g = torch.Generator().manual_seed(SEED)
    ref, par = Curriculum(150.0, window=4), Curriculum(150.0, window=4)
    per = 6
    mine = slice(dist.rank * per, (dist.rank + 1) * per)
    for _ in range(12):
        finished = torch.rand(per * dist.world, generator=g) < 0.6
        success = torch.rand(per * dist.world, generator=g) < 0.97
        ref.update(success, finished)
        par.update(success[mine], finished[mine], reduce=dist.sum)
    same = all(torch.equal(ref.state_dict()[k], par.state_dict()[k]) for k in ("eps", "anneals", "episodes", "successes"))
    return {"same": same, "rate_diff": float((ref.rate - par.rate).abs()), "anneals": int(par.anneals)}


def _learner(trainer) -> dict[str, torch.Tensor]:
    sac = trainer.sac
    out = {f"{name}.{k}": v for name in ("actor", "critic", "target_critic", "obs_norm")
           for k, v in getattr(sac, name).state_dict().items()}
    out["log_alpha"] = sac.log_alpha.detach()
    out |= {f"curriculum.{k}": v for k, v in trainer.curriculum.state_dict().items()}
    out |= {"collector.obs": trainer.collector.obs, "collector.steps": trainer.collector.steps}
    out |= {f"buffer.{k}": v for k, v in trainer.buffer.state_dict().items() if isinstance(v, torch.Tensor)}
    return out


def _check_training(dist, out: str, goals: str) -> dict:
    from c3po.train import Trainer
    from chronogem.distributed import parameters_agree

    straight = Trainer("maze", goals, os.path.join(out, "straight"), CFG, dist=dist)
    straight.run(progress=False)

    def rank0_stops(record, trainer):  # one rank asks; every rank must stop at the same step
        return dist.rank == 0 and record["env_steps"] == STOP_AT

    first = Trainer("maze", goals, os.path.join(out, "resumed"), CFG, dist=dist)
    first.run(progress=False, callback=rank0_stops)
    stopped_at = first.env_steps
    second = Trainer("maze", goals, os.path.join(out, "resumed"), CFG, dist=dist, resume=True)
    resumed_at = second.env_steps
    second.run(progress=False)
    a, b = _learner(straight), _learner(second)
    # each process acts on its own random stream: the first stored actions differ between processes
    firsts = dist.gather(straight.buffer.action[:4].contiguous()).reshape(dist.world, -1)
    # a one-process checkpoint (written by the test before the spawn) continues on W processes
    grown = Trainer("maze", goals, os.path.join(out, "single"), CFG, dist=dist, resume=True)
    grown_from = grown.env_steps
    grown.run(progress=False)
    # an error on one process stops all of them (no one is left waiting in a collective)
    from c3po import run_folder

    folder = os.path.join(out, "straight" if dist.rank == 0 else "nowhere")
    try:
        Trainer("maze", goals, folder, CFG, dist=dist, resume=True)
        start_error = "none"
    except (RuntimeError, FileNotFoundError) as err:
        start_error = type(err).__name__

    def disk_full(*args, **kwargs):
        raise OSError("No space left on device")

    kept, run_folder.atomic_file = run_folder.atomic_file, disk_full
    try:
        grown.save_checkpoint()
        write_error = "none"
    except (RuntimeError, OSError) as err:
        write_error = type(err).__name__
    finally:
        run_folder.atomic_file = kept
    return {
        "env_steps": straight.env_steps, "updates": straight.updates, "local_envs": straight.collector.num_envs,
        "eps": float(straight.curriculum.eps), "anneals": int(straight.curriculum.anneals),
        "agree": parameters_agree(torch.nn.ModuleList(straight.sac.modules()), dist),
        "stopped_at": stopped_at, "resumed_at": resumed_at,
        "exact_resume": a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a),
        "history_len": len(second.history),
        "actions_differ": all(not torch.equal(firsts[0], firsts[r]) for r in range(1, dist.world)),
        "evaluated": all(math.isfinite(r.get("eval_success@4", math.nan)) for r in straight.history[1::2]),
        "grown_from": grown_from, "grown_to": grown.env_steps,
        "grown_agree": parameters_agree(torch.nn.ModuleList(grown.sac.modules()), dist),
        "start_error": start_error, "write_error": write_error,
    }


def _checks(dist, out: str, goals: str) -> dict:
    return {"sac": _check_sac(dist), "curriculum": _check_curriculum(dist),
            "training": _check_training(dist, out, goals)}


@pytest.fixture(scope="module", params=[2, pytest.param(3, marks=pytest.mark.slow)], ids=lambda w: f"W={w}")
def runs(request, tmp_path_factory):
    world = request.param
    out = str(tmp_path_factory.mktemp(f"c3po_dist{world}"))
    goals = _goal_file(os.path.join(out, "goals.npz"))
    from c3po.train import Trainer

    torch.set_num_threads(1)
    Trainer("maze", goals, os.path.join(out, "single"), dataclasses.replace(CFG, total_env_steps=STOP_AT)).run(
        progress=False)
    return world, out, goals, run_ranks(_checks, world, out, goals)


def test_data_parallel_update_is_the_update_of_the_concatenated_batch(runs) -> None:
    for f in runs[3]:
        s = f["sac"]
        assert s["agree"] and s["max_diff"] < 1e-5 and s["moved"] > 1e-3, s


def test_curriculum_is_global(runs) -> None:
    for f in runs[3]:
        c = f["curriculum"]
        assert c["same"] and c["rate_diff"] < 1e-6 and c["anneals"] > 0, c


def test_distributed_run_agrees_through_an_anneal_stops_together_and_resumes_exactly(runs) -> None:
    world, out, _, found = runs
    t0 = found[0]["training"]
    for f in found:
        t = f["training"]
        assert t["agree"] and t["env_steps"] == CFG.total_env_steps and t["local_envs"] == CFG.num_envs // world
        assert t["anneals"] > 0 and t["eps"] < CFG.initial_eps
        assert (t["eps"], t["anneals"], t["updates"]) == (t0["eps"], t0["anneals"], t0["updates"])  # global eps
        assert t["stopped_at"] == t["resumed_at"] == STOP_AT, t  # rank 0 asked, every rank stopped there
        assert t["exact_resume"], f["rank"]
        assert t["actions_differ"] and t["evaluated"], t
        assert (t["grown_from"], t["grown_to"]) == (STOP_AT, CFG.total_env_steps) and t["grown_agree"], t
        # rank 0 could start (its folder is fine) and write (its disk is not): both errors reached everyone
        assert t["start_error"] == ("RuntimeError" if f["rank"] == 0 else "FileNotFoundError"), t
        assert t["write_error"] == ("OSError" if f["rank"] == 0 else "RuntimeError"), t
    # rank 0 alone wrote the files
    assert sorted(os.listdir(os.path.join(out, "straight"))) == ["checkpoint.pt", "config.json", "metrics.csv",
                                                                  "policy.pt", "training.png"]
    rows = open(os.path.join(out, "straight", "metrics.csv")).read().splitlines()
    assert len(rows) == 1 + CFG.total_env_steps // CFG.log_every


def test_checkpoint_of_w_processes_resumes_on_one(runs) -> None:
    """On another number of processes the run continues from the same learner, curriculum, counters, envs
    and stored transitions (re-dealt), with new random streams."""
    from c3po.train import Trainer, load_checkpoint

    world, out, goals, _ = runs
    path = os.path.join(out, "straight")
    saved = load_checkpoint(os.path.join(path, "checkpoint.pt"))
    assert saved["world"] == world and len(saved["buffer"]) == world and len(saved["collector"]["key"]) == world
    longer = dataclasses.replace(CFG, total_env_steps=CFG.total_env_steps + 120)
    one = Trainer("maze", goals, path, longer, resume=True)
    assert one.env_steps == CFG.total_env_steps and one.collector.num_envs == CFG.num_envs
    assert torch.equal(one.sac.actor.net[0].weight.detach(), saved["sac"]["actor"]["net.0.weight"])
    assert float(one.curriculum.eps) == float(saved["curriculum"]["eps"])
    assert int(one.buffer.size()) == sum(len(seg["obs"]) for seg in saved["buffer"])
    assert torch.equal(one.collector.obs, saved["collector"]["obs"])
    one.run(progress=False)
    assert one.env_steps == longer.total_env_steps and np.isfinite(one.history[-1]["critic_loss"])


def test_uneven_sizes_are_a_clear_error(tmp_path) -> None:
    from c3po.train import Trainer
    from chronogem.distributed import Dist

    goals = _goal_file(str(tmp_path / "goals.npz"))
    with pytest.raises(ValueError, match=r"num_envs=12 must be divisible by the number of processes \(5\)"):
        Trainer("maze", goals, str(tmp_path / "run"), CFG, dist=Dist(rank=0, world=5))


def test_cli_train_under_torchrun_writes_once(tmp_path) -> None:
    goals = _goal_file(str(tmp_path / "goals.npz"))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(free_port()), "-m", "c3po.cli", "train", "--env", "maze", "--goals", goals,
           "--out", str(out), "--steps", "240", "--num-envs", "12", "--batch-size", "24", "--hidden", "16,16",
           "--learning-starts", "48", "--buffer-size", "480", "--episode-length", "10", "--num-train-goals", "64",
           "--num-eval-goals", "16", "--eval-every", "0", "--log-every", "120", "--no-tensorboard", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stdout.count("C3PO on maze") == 1 and "on 2 processes" in proc.stdout
    assert sorted(os.listdir(out)) == ["checkpoint.pt", "config.json", "metrics.csv", "policy.pt", "training.png"]
    assert len(open(out / "metrics.csv").read().splitlines()) == 3


def test_a_checkpoint_of_an_older_layout_is_refused_by_name(tmp_path) -> None:
    """Layouts /1 (one process) and /2 (the trainer's attributes) are refused with the format named and what
    to do, before anything is built; the current one resumes and continues exactly (``_learner`` equal)."""
    from c3po.checkpoint import CHECKPOINT_FORMAT, OLD_FORMATS
    from c3po.train import Trainer, load_checkpoint

    goals = _goal_file(str(tmp_path / "goals.npz"))
    half = dataclasses.replace(CFG, total_env_steps=STOP_AT, eval_every=0)
    whole = dataclasses.replace(half, total_env_steps=CFG.total_env_steps)
    straight = Trainer("maze", goals, str(tmp_path / "straight"), whole)
    straight.run(progress=False)
    Trainer("maze", goals, str(tmp_path / "run"), half).run(progress=False)
    path = tmp_path / "run" / "checkpoint.pt"
    ckpt = load_checkpoint(str(path))
    assert ckpt["format"] == CHECKPOINT_FORMAT and ckpt["world"] == 1 and ckpt["loop"]["env_steps"] == STOP_AT
    for old in OLD_FORMATS:
        torch.save({**ckpt, "format": old}, tmp_path / "old.pt")
        with pytest.raises(ValueError, match=f"older layout '{old}'.*start the run again"):
            load_checkpoint(str(tmp_path / "old.pt"))
    resumed = Trainer("maze", goals, str(tmp_path / "run"), whole, resume=True)
    resumed.run(progress=False)
    a, b = _learner(straight), _learner(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_replay_dealt_to_another_number_of_processes_keeps_age_order() -> None:
    """Wrapped rings are read oldest first and merged by age, so each new ring overwrites the oldest
    transitions first; every stored transition lands on exactly one process."""
    from c3po.checkpoint import _deal_buffer

    def segment(ages: list[int], written: int, capacity: int) -> dict:
        t = torch.tensor(ages, dtype=torch.float32)
        return {"obs": t[:, None], "action": t[:, None], "reward": t, "next_obs": t[:, None],
                "terminated": torch.zeros(len(ages), dtype=torch.bool), "capacity": capacity,
                "written": torch.tensor(written), "offered": written}

    # two rings of 4 that wrapped: slot order [4, 5, 2, 3] (written 6) and [8, 9, 10, 7] (written 7),
    # the numbers being each transition's age rank (higher: newer)
    segs = [segment([4, 5, 2, 3], 6, 4), segment([8, 9, 10, 7], 7, 4)]
    one = _deal_buffer(segs, 0, 1, 8)
    assert one["reward"].tolist() == [2, 7, 3, 8, 4, 9, 5, 10]  # each ring oldest first, interleaved by age
    assert int(one["written"]) == 8 and one["offered"] == 13
    three = [_deal_buffer(segs, r, 3, 4)["reward"].tolist() for r in range(3)]
    assert sorted(sum(three, [])) == sorted(one["reward"].tolist())
    assert three[0] == one["reward"].tolist()[0::3]
    assert _deal_buffer(segs, 1, 2, 4) is segs[1]  # same number of processes: each keeps its own, exactly
