"""C3PO: the goal-conditioned reward and success against closed forms, the task's observation and in-graph
goal resets, the curriculum rule and its threshold as data of compiled code, clear errors before anything
compiles, exact checkpoint/resume, the exported policy's contract, and learning to reach goals in the maze."""

from __future__ import annotations

import csv
import hashlib
import json
import dataclasses
import math
import os
import signal

import jax
import numpy as np
import pytest
import torch

import c3po
from c3po.cli import main
from c3po.goals import GoalLayout, goal_layout
from c3po.config import c3po_config, with_settings
from c3po.train import C3POConfig, Trainer, read_checkpoint_config
from chronogem import dataset, envs
from chronogem.dataset import load_goals
from chronogem.agents import Collector, uniform_policy
from chronogem.options import field_docs

START = np.array([50.0, 0.0], np.float32)  # the default maze's start point, in a 90 x 200 room


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _disc_goals(n: int, radius: float = 10.0, seed: int = 0) -> np.ndarray:
    """(n, 2) maze goals uniform in a disc around the start (all in the start room, no wall in between)."""
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    theta = rng.uniform(0.0, 2 * np.pi, n)
    return (START + np.stack([r * np.cos(theta), r * np.sin(theta)], 1)).astype(np.float32)


def _goal_file(path: str, env: str = "maze", n: int = 160) -> str:
    obs = _disc_goals(n) if env == "maze" else np.random.default_rng(0).normal(size=(n, 12)).astype(np.float32)
    dataset.save_goals(path, env=env, obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=0)
    return path


# -- the goal-conditioned view ------------------------------------------------------------------------


def test_body_points_reward_and_success_closed_forms() -> None:
    hopper = envs.make("hopper")  # building the model compiles nothing
    layout = goal_layout(hopper)
    assert layout == GoalLayout(num_bodies=4, coord=3, torso_z=2)  # torso, thigh, leg, foot; torso first
    goal = torch.arange(12, dtype=torch.float32).reshape(1, 12)
    offsets = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 1, 1]])  # squared norms 0, 1, 4, 3
    obs = goal + offsets.reshape(1, 12)
    points = c3po.body_points(hopper, obs)
    assert points.shape == (1, 4, 3)
    torch.testing.assert_close(points[0, 2], torch.tensor([6.0, 9.0, 8.0]))  # leg: goal (6, 7, 8) + (0, 2, 0)
    next_obs = torch.cat([obs, goal], 1)
    for eps, expected in ((5.0, True), (4.0, False), (3.0, False)):  # strict: |r| < eps
        reward, terminated, distance = c3po.goal_reward(next_obs, layout, torch.tensor(eps))
        torch.testing.assert_close(reward, torch.tensor([-4.0]))
        torch.testing.assert_close(distance, torch.tensor([4.0]))
        assert terminated.tolist() == [expected], eps

    maze = envs.make("maze")
    assert c3po.body_points("maze", torch.zeros(7, 2)).shape == (7, 1, 2)
    two = torch.tensor([[53.0, 4.0, 50.0, 0.0], [50.0, 0.0, 50.0, 0.0]])  # 3-4-5 triangle, then on the goal
    r, t, _ = c3po.goal_reward(two, goal_layout(maze), torch.tensor(25.5))
    torch.testing.assert_close(r, torch.tensor([-25.0, 0.0]))
    assert t.tolist() == [True, True]
    with pytest.raises(ValueError, match="must end in 2 coordinates"):
        c3po.body_points(maze, torch.zeros(3, 4))


def test_humanoid_pays_for_falling_below_the_torso_height() -> None:
    humanoid = envs.make("humanoid")
    task = c3po.GoalTask(humanoid, np.zeros((3, 39), np.float32), torch.tensor(0.5),
                         fall_height=envs.spec("humanoid").min_torso_height, fall_penalty=10.0)
    assert task.layout.torso_z == 2 and task.obs_dim == 78
    assert task.layout.torso_z == humanoid._torso_col + 2  # the column env.torso_height reads
    obs = torch.zeros(2, 39)
    obs[0, 2], obs[1, 2] = 1.2, 0.5  # torso height: standing, fallen
    obs[:, 5] = 0.3  # lwaist z: a second body off its goal, nearer than the torso (the max picks the torso)
    reward, terminated = task.reward(None, None, torch.cat([obs, torch.zeros(2, 39)], 1))
    torch.testing.assert_close(reward, torch.tensor([-1.44, -0.25 - 10.0]))
    assert terminated.tolist() == [False, True]  # a fall is penalised, not an ending; the 2nd is within eps
    with pytest.raises(ValueError, match="no torso"):
        c3po.GoalTask(envs.make("maze"), np.zeros((3, 2), np.float32), torch.tensor(1.0), fall_height=0.8)


def test_goal_task_on_a_body_observes_its_positions_then_the_goal() -> None:
    """The one body test (its jitted reset compiles in a few seconds): hopper's layout on real states."""
    hopper = envs.make("hopper")
    goals = np.random.default_rng(0).normal(size=(10, 12)).astype(np.float32)
    task = c3po.GoalTask(hopper, goals, torch.tensor(1.0))
    state = jax.jit(lambda k: task.reset(k, 4))(jax.random.key(0))
    obs = np.array(task.observe(state))
    assert obs.shape == (4, 24)
    np.testing.assert_array_equal(obs[:, :12], np.asarray(hopper.observe(state.env)))
    np.testing.assert_array_equal(obs[:, 12:], goals[np.asarray(state.goal_index)])
    np.testing.assert_array_equal(obs[:, task.layout.torso_z], np.asarray(hopper.torso_height(state.env)))
    points = c3po.body_points(hopper, torch.as_tensor(obs[:, :12]))
    torch.testing.assert_close(points[:, 0], torch.as_tensor(obs[:, :3]))  # the torso's (x, y, z)


class CountingGoalTask(c3po.GoalTask):
    """Counts how often JAX traces the task's reset and step."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.traces = {"reset": 0, "step": 0}

    def reset(self, key, num):
        self.traces["reset"] += 1
        return super().reset(key, num)

    def step(self, state, action):
        self.traces["step"] += 1
        return super().step(state, action)


def test_goal_task_observes_the_goal_and_finished_envs_draw_fresh_goals_in_graph() -> None:
    goals = _disc_goals(40)
    eps = torch.tensor(0.0)  # nothing succeeds: episodes end by the time limit
    task = CountingGoalTask(envs.make("maze"), goals, eps)
    num = 256
    collector = Collector(task, num, episode_length=1, key=jax.random.key(0))
    state = collector.state
    np.testing.assert_array_equal(np.asarray(state.goal), goals[np.asarray(state.goal_index)])
    obs = collector.obs
    assert obs.shape == (num, 4)
    torch.testing.assert_close(obs[:, :2], torch.as_tensor(START).expand(num, 2))  # env observation first
    torch.testing.assert_close(obs[:, 2:], torch.as_tensor(np.array(state.goal)))  # then the goal

    policy = uniform_policy(task.action_low, task.action_high)
    seen = {tuple(g) for g in obs[:, 2:].tolist()}
    for _ in range(3):
        before = collector.obs[:, 2:].clone()
        batch = collector.collect(policy)
        torch.testing.assert_close(batch["next_obs"][:, 2:], before)  # the goal holds through the step
        assert batch["truncated"].all() and not batch["terminated"].any()
        after = collector.obs[:, 2:]
        assert (after != before).any(1).float().mean() > 0.8  # redrawn: same goal only by chance (1/40)
        assert {tuple(g) for g in after.tolist()} <= {tuple(g) for g in goals.tolist()}
        seen |= {tuple(g) for g in after.tolist()}
    assert len(seen) == 40  # uniform over the 40 training goals
    eps.fill_(1e9)  # the task holds eps by reference: now every step succeeds and terminates
    batch = collector.collect(policy)
    assert batch["terminated"].all() and batch["episode_done"].all()
    assert task.traces == {"reset": 2, "step": 1}  # the initial reset and the in-graph reset of done envs

    seq = c3po.GoalTask(envs.make("maze"), goals, eps, sequential=True)
    np.testing.assert_array_equal(np.asarray(seq.reset(jax.random.key(1), 50).goal_index), np.arange(50) % 40)


# -- the curriculum -----------------------------------------------------------------------------------


def test_curriculum_anneals_by_the_multiplier_only_above_the_threshold() -> None:
    cur = c3po.Curriculum(initial_eps=2.0, threshold=0.9, multiplier=0.99, window=10)
    yes, no = torch.ones(4, dtype=torch.bool), torch.zeros(4, dtype=torch.bool)
    one = torch.tensor([True, False, False, False])
    cur.rate.fill_(0.95)
    cur.update(success=yes, finished=no)  # nothing finished: nothing changes, even above the threshold
    assert cur.rate.item() == pytest.approx(0.95) and cur.eps.item() == pytest.approx(2.0)
    cur.update(success=one, finished=one)  # one success: rate 0.9 * 0.95 + 0.1 = 0.955 > 0.9
    assert cur.rate.item() == pytest.approx(0.955) and cur.eps.item() == pytest.approx(1.98)
    cur.update(success=no, finished=one)  # one failure: 0.8595, below: eps stays
    assert cur.rate.item() == pytest.approx(0.8595) and cur.eps.item() == pytest.approx(1.98)
    assert cur.anneals.item() == 1 and cur.episodes.item() == 2 and cur.successes.item() == 1
    # success where not finished does not count
    cur.update(success=yes, finished=no | one)
    assert cur.rate.item() == pytest.approx(0.8595 * 0.9 + 0.1)

    # k episodes at once == k single-episode updates when their outcomes agree, and one anneal per step
    a = c3po.Curriculum(1.0, window=8)
    b = c3po.Curriculum(1.0, window=8)
    for _ in range(3):
        a.update(torch.ones(40, dtype=torch.bool), torch.ones(40, dtype=torch.bool))
        for _ in range(40):
            b.update(torch.ones(1, dtype=torch.bool), torch.ones(1, dtype=torch.bool))
    assert a.rate.item() == pytest.approx(b.rate.item(), rel=1e-5)
    assert a.anneals.item() == 3 and a.eps.item() == pytest.approx(0.99**3)


def test_annealed_eps_changes_what_the_compiled_reward_does_without_recompiling() -> None:
    compilations = []

    def counting_backend(gm, example_inputs):
        compilations.append(gm)
        return gm.forward

    cur = c3po.Curriculum(initial_eps=1.0, multiplier=0.5, window=1)
    task = c3po.GoalTask(envs.make("maze"), _disc_goals(4), cur.eps)
    reward = torch.compile(task.reward, backend=counting_backend)  # reads task.eps inside the graph
    explicit = torch.compile(lambda x, eps: c3po.success(c3po.goal_distance(x[:, None, :2], x[:, None, 2:]), eps),
                             backend=counting_backend)
    d = torch.tensor([0.3, 0.7, 1.5]).sqrt()
    next_obs = torch.stack([d, torch.zeros(3), torch.zeros(3), torch.zeros(3)], 1)  # squared distances 0.3, 0.7, 1.5
    before = (reward(None, None, next_obs)[1].tolist(), explicit(next_obs, cur.eps).tolist())
    cur.update(torch.ones(1, dtype=torch.bool), torch.ones(1, dtype=torch.bool))  # rate 1 > 0.9: eps 0.5
    assert cur.eps.item() == 0.5
    after = (reward(None, None, next_obs)[1].tolist(), explicit(next_obs, cur.eps).tolist())
    assert before == ([True, True, False], [True, True, False])
    assert after == ([True, False, False], [True, False, False])
    assert len(compilations) == 2  # one graph per function, each traced once: eps is an input, not a constant


class BlowingUpMaze:
    """The maze, except that the physics of an env given a first action coordinate above 0.9 turns NaN
    (5% of uniform random actions): what a diverging MJX body looks like to the trainer."""

    def __init__(self, maze: envs.Env):
        self.maze = maze

    def __getattr__(self, name):
        return getattr(self.maze, name)

    def step(self, state, action):
        nxt = self.maze.step(state, action)
        pos = jax.numpy.where((action[:, 0] > 0.9)[:, None], jax.numpy.nan, nxt.physics["pos"])
        return dataclasses.replace(nxt, physics={"pos": pos}, obs=pos)


def test_diverged_envs_restart_are_counted_and_never_learned_from(tmp_path, monkeypatch) -> None:
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    make = envs.make
    monkeypatch.setattr(envs, "make", lambda name, **kw: BlowingUpMaze(make(name, **kw)))
    trainer = Trainer("maze", goals, os.path.join(tmp_path, "run"), dataclasses.replace(TINY, eval_every=0))
    history = trainer.run(progress=False)
    assert history[-1]["diverged"] > 10 and trainer.env_steps == TINY.total_env_steps
    stored = trainer.buffer.state_dict()
    assert stored["obs"].shape[0] == TINY.sac.buffer_size  # full, with only finite transitions
    assert all(torch.isfinite(stored[k]).all() for k in ("obs", "reward", "next_obs"))
    assert torch.isfinite(trainer.collector.obs).all()
    assert all(math.isfinite(h["critic_loss"]) for h in history[1:])


# -- errors before anything compiles ------------------------------------------------------------------


def test_wrong_env_or_missing_goal_file_fails_before_anything_is_built(tmp_path, monkeypatch, capsys) -> None:
    hopper_goals = _goal_file(os.path.join(tmp_path, "hopper.npz"), env="hopper")
    missing = os.path.join(tmp_path, "missing.npz")

    def no_build(*args, **kwargs):
        raise AssertionError("an env was built before the goal file was checked")

    monkeypatch.setattr(envs, "make", no_build)
    with pytest.raises(ValueError, match="for env 'hopper', not 'maze'"):
        Trainer("maze", hopper_goals, os.path.join(tmp_path, "a"), C3POConfig())
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Trainer("maze", missing, os.path.join(tmp_path, "a"), C3POConfig())
    with pytest.raises(ValueError, match="cannot split 160 distinct goals"):
        Trainer("maze", _goal_file(os.path.join(tmp_path, "maze.npz")), os.path.join(tmp_path, "a"), C3POConfig())
    assert main(["train", "--env", "maze", "--goals", hopper_goals, "--out", str(tmp_path / "b")]) == 2
    assert "for env 'hopper', not 'maze'" in capsys.readouterr().err
    assert main(["train", "--env", "maze", "--goals", missing, "--out", str(tmp_path / "b")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["train", "--env", "pong", "--goals", missing, "--out", str(tmp_path / "b")]) == 2
    assert "unknown env 'pong'" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "a") and not os.path.exists(tmp_path / "b")


def test_every_config_field_is_documented() -> None:
    assert {f.name for f in dataclasses.fields(C3POConfig)} <= set(field_docs(C3POConfig))
    paper = C3POConfig()
    sac = paper.sac
    assert (paper.num_envs, sac.batch_size, sac.gamma, sac.lr) == (1024, 1024, 0.98, 3e-5)
    assert (sac.learning_starts, sac.buffer_size, sac.hidden) == (2**13, 2**20, (1024,) * 4)
    assert (paper.eps_threshold, paper.eps_multiplier, paper.episode_length) == (0.9, 0.99, 128)
    assert sac.normalize_obs and paper.reward_scale == 1.0
    assert sac.updates_per_step * paper.episode_length == 32 * paper.episode_length  # per actor episode


# -- checkpoints --------------------------------------------------------------------------------------

TINY = c3po_config(total_env_steps=480, num_envs=8, episode_length=10, batch_size=32, gamma=0.9, lr=1e-3,
                  hidden=(32, 32), init_alpha=0.1, learning_starts=64, buffer_size=400, updates_per_step=2.0,
                  initial_eps=150.0, success_window=16, num_train_goals=64, num_eval_goals=16, eval_every=160,
                  eval_eps=(4.0, 1.0), log_every=80, checkpoint_every=160, reward_scale=0.01, tensorboard=False)


def _learner_tensors(t: Trainer) -> dict[str, torch.Tensor]:
    out = {f"actor.{k}": v for k, v in t.sac.actor.state_dict().items()}
    out |= {f"critic.{k}": v for k, v in t.sac.critic.state_dict().items()}
    out |= {f"target.{k}": v for k, v in t.sac.target_critic.state_dict().items()}
    out |= {f"norm.{k}": v for k, v in t.sac.obs_norm.state_dict().items()}
    out["log_alpha"] = t.sac.log_alpha.detach()
    for name in ("actor_optimizer", "critic_optimizer"):
        for i, s in getattr(t.sac, name).state_dict()["state"].items():
            out |= {f"{name}.{i}.{k}": v for k, v in s.items()}
    out |= {f"curriculum.{k}": v for k, v in t.curriculum.state_dict().items()}
    out |= {f"buffer.{k}": v for k, v in t.buffer.state_dict().items() if isinstance(v, torch.Tensor)}
    out |= {"collector.obs": t.collector.obs, "collector.steps": t.collector.steps,
            "collector.return": t.collector.episode_return}
    return out


def _comparable(history: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("time_s", "env_steps_per_s", "updates_per_s")} for r in history]


def test_interrupt_then_resume_equals_one_straight_run(tmp_path) -> None:
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    straight = Trainer("maze", goals, os.path.join(tmp_path, "straight"), TINY)
    straight.run(progress=False)

    def ctrl_c_at_240(record, trainer):
        if record["env_steps"] == 240:
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C does: the loop stops at the step boundary

    out = os.path.join(tmp_path, "resumed")
    first = Trainer("maze", goals, out, TINY)
    first.run(progress=False, callback=ctrl_c_at_240)
    assert first.interrupted and first.env_steps == 240
    assert read_checkpoint_config(out) == TINY
    with pytest.raises(FileExistsError, match="already holds a C3PO run"):
        Trainer("maze", goals, out, TINY)
    with pytest.raises(ValueError, match=r"different config \(lr: 0.001 -> 0.01\)"):
        Trainer("maze", goals, out, with_settings(TINY, lr=1e-2), resume=True)

    second = Trainer("maze", goals, out, TINY, resume=True)
    assert second.env_steps == 240 and second.updates == first.updates
    second.run(progress=False)
    assert second.env_steps == straight.env_steps == 480 and second.updates == straight.updates
    a, b = _learner_tensors(straight), _learner_tensors(second)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert _comparable(second.history) == _comparable(straight.history)  # losses, success, eps, evals
    # the comparison covers annealed eps (a tolerant start: every goal is within sqrt(150) of the start)
    assert straight.curriculum.anneals.item() > 0 and straight.curriculum.eps.item() < 150
    # the resumed collector and evaluator reuse their compilations: nothing was retraced by the restore
    assert second.collector._step_fn._cache_size() == 1 and second.collector._reset_done_fn._cache_size() == 1
    with open(os.path.join(out, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["env_steps"])) for r in rows] == list(range(80, 481, 80))
    assert math.isfinite(float(rows[-1]["eval_success@1"]))


def test_a_folder_holding_another_run_is_refused_unless_overwritten(tmp_path) -> None:
    """`c3po train` never writes beside another command's output: a folder holding files but no checkpoint
    (here a `chronogem explore` run's manifest and goals) is refused; with overwrite the run replaces it."""
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    out = os.path.join(tmp_path, "explore_run")
    os.makedirs(out)
    for name in ("run.json", "goals.npz", "heatmap.png"):
        with open(os.path.join(out, name), "w") as f:
            f.write("{}")
    with pytest.raises(FileExistsError, match="already holds files but no checkpoint.pt"):
        Trainer("maze", goals, out, TINY)
    assert sorted(os.listdir(out)) == ["goals.npz", "heatmap.png", "run.json"]
    with pytest.raises(ValueError, match="exclude each other"):
        Trainer("maze", goals, out, TINY, resume=True, overwrite=True)
    trainer = Trainer("maze", goals, out, dataclasses.replace(TINY, total_env_steps=80), overwrite=True)
    trainer.run(progress=False)
    assert sorted(os.listdir(out)) == ["checkpoint.pt", "config.json", "metrics.csv", "policy.pt", "training.png"]
    with pytest.raises(ValueError, match="is a file, not a folder"):
        Trainer("maze", goals, os.path.join(goals, "sub"), TINY)


def test_a_resume_removes_killed_writes_and_rewrites_a_policy_of_another_checkpoint(tmp_path) -> None:
    """A kill mid-write leaves atomic_write's temporaries, and a kill between the checkpoint's write and the
    policy's leaves a policy of another step: a resume removes the first and rewrites the second from the
    checkpoint it resumes, and the completed run leaves no temporary behind."""
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    out = os.path.join(tmp_path, "run")

    def stop_at_160(record, trainer):
        return record["env_steps"] == 160

    first = Trainer("maze", goals, out, TINY)
    first.run(progress=False, callback=stop_at_160)
    older = torch.load(os.path.join(out, "policy.pt"), weights_only=True)
    meta = json.loads(older["meta"])
    assert meta["env_steps"] == 160
    stale = {**older, "meta": json.dumps({**meta, "env_steps": 80})}  # as if killed after the checkpoint at 160
    torch.save(stale, os.path.join(out, "policy.pt"))
    with pytest.raises(ValueError, match=r"\(80 env steps\) does not belong to the checkpoint beside it \(160 env"):
        c3po.load_policy(out)  # a reader never takes the policy of another step for the run's
    for junk in (".checkpoint.pt-k2j3x8_q.tmp", ".policy.pt-a81xq0zz.tmp", ".metrics.csv-q0w9e8r7.tmp"):
        with open(os.path.join(out, junk), "wb") as f:
            f.write(b"half")
    second = Trainer("maze", goals, out, TINY, resume=True)
    assert sorted(f for f in os.listdir(out) if f.startswith(".")) == []
    assert c3po.load_policy(out).meta["env_steps"] == 160  # the checkpoint's policy again
    second.run(progress=False)
    assert sorted(os.listdir(out)) == ["checkpoint.pt", "config.json", "metrics.csv", "policy.pt", "training.png"]
    assert c3po.load_policy(out).meta["env_steps"] == c3po.load_checkpoint(os.path.join(out, "checkpoint.pt"))[
        "loop"]["env_steps"] == 480


def test_missing_or_corrupt_checkpoint_is_a_clear_error(tmp_path, capsys) -> None:
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    out = os.path.join(tmp_path, "run")
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        Trainer("maze", goals, out, TINY, resume=True)
    Trainer("maze", goals, out, dataclasses.replace(TINY, total_env_steps=16, eval_every=0)).run(progress=False)
    path = os.path.join(out, "checkpoint.pt")
    with open(path, "r+b") as f:  # a crash of another writer, or a damaged disk
        f.truncate(os.path.getsize(path) // 2)
    with pytest.raises(ValueError, match="corrupt or unreadable checkpoint"):
        Trainer("maze", goals, out, TINY, resume=True)
    torch.save({"format": "something else"}, path)
    with pytest.raises(ValueError, match="not a C3PO checkpoint"):
        Trainer("maze", goals, out, TINY, resume=True)
    assert main(["train", "--env", "maze", "--goals", goals, "--out", out, "--resume"]) == 2
    assert "not a C3PO checkpoint" in capsys.readouterr().err


def test_cli_trains_resumes_and_writes_a_loadable_policy(tmp_path, capsys) -> None:
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    out = os.path.join(tmp_path, "run")
    common = ["train", "--env", "maze", "--goals", goals, "--out", out, "--no-progress"]
    small = ["--num-envs", "8", "--episode-length", "10", "--batch-size", "32", "--hidden", "16,16",
             "--learning-starts", "32", "--buffer-size", "400", "--updates-per-step", "1", "--num-train-goals", "64",
             "--num-eval-goals", "16", "--eval-every", "0", "--log-every", "40", "--no-tensorboard"]
    assert main(common + small + ["--steps", "80"]) == 0
    assert sorted(os.listdir(out)) == ["checkpoint.pt", "config.json", "metrics.csv", "policy.pt", "training.png"]
    assert main(common + ["--resume", "--steps", "160"]) == 0  # the saved config, a longer run
    assert read_checkpoint_config(out).sac.hidden == (16, 16)
    assert main(common + ["--resume", "--hidden", "8"]) == 2
    assert "cannot resume" in capsys.readouterr().err

    policy = c3po.load_policy(out)
    assert policy.meta["env"] == "maze" and policy.meta["env_steps"] == 160
    obs, goal = torch.as_tensor(_disc_goals(5, seed=1)), torch.as_tensor(_disc_goals(5, seed=2))
    action = policy(obs, goal)
    assert action.shape == (5, 2) and (action.abs() <= 1).all()
    torch.testing.assert_close(policy(obs[0], goal[0]), action[0])  # unbatched works too
    assert policy(obs[None], goal[None]).shape == (1, 5, 2)
    checkpoint = c3po.load_checkpoint(os.path.join(out, "checkpoint.pt"))
    from chronogem.agents import SAC

    sac = SAC(4, 2, -np.ones(2), np.ones(2), read_checkpoint_config(out).sac)
    sac.load_state_dict(checkpoint["sac"])  # the policy file holds the checkpoint's actor
    torch.testing.assert_close(action, sac.act(torch.cat([obs, goal], 1), deterministic=True))
    with pytest.raises(ValueError, match=r"must both have shape \(\.\.\., 2\)"):
        policy(obs, goal[:, :1])
    with pytest.raises(ValueError, match="must both have shape"):
        policy(torch.zeros(5, 4), torch.zeros(5, 4))
    with pytest.raises(FileNotFoundError):
        c3po.load_policy(os.path.join(tmp_path, "nowhere"))
    bad = obs.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(ValueError, match="maze: obs hold NaN or inf"):
        policy(bad, goal)
    with pytest.raises(ValueError, match="maze: goal hold NaN or inf"):
        policy(obs, goal / torch.tensor([1.0, 0.0]))  # inf in the second coordinate
    unchecked = policy(bad, goal, check_finite=False)  # a collector's rollouts: NaN in, NaN out, row by row
    assert torch.isnan(unchecked[3]).all() and torch.equal(unchecked[:3], action[:3])


def test_a_run_records_the_goal_file_it_trained_on_when_given_the_loaded_set(tmp_path) -> None:
    """`c3po train` loads the goal file before building anything and hands the Trainer the loaded set: the
    run's config.json still names that file and its sha256 (and a set built in memory names none)."""
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    with open(goals, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    loaded = load_goals(goals, env="maze")
    assert loaded.source == goals and loaded.subset(torch.arange(3)).source == goals
    out = os.path.join(tmp_path, "run")
    Trainer("maze", loaded, out, dataclasses.replace(TINY, total_env_steps=80)).run(progress=False)
    with open(os.path.join(out, "config.json")) as f:
        recorded = json.load(f)["inputs"]
    assert recorded == {"goals": {"path": goals, "sha256": digest}}
    in_memory = dataclasses.replace(loaded, source=None)
    out2 = os.path.join(tmp_path, "run2")
    Trainer("maze", in_memory, out2, dataclasses.replace(TINY, total_env_steps=80)).run(progress=False)
    with open(os.path.join(out2, "config.json")) as f:
        assert json.load(f)["inputs"] == {}

