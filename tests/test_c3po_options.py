"""C3PO's learning options, each against what it promises: successes relabelled at today's eps
(``relabel_success``), one standardisation for an observation and its goal (``tie_goal_norm``), and the
env's velocities beside the positions (``observe_velocity``), through training, the saved policy and its
evaluation."""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np
import pytest
import torch

import c3po
from c3po.evaluate import evaluate_policy
from c3po.config import c3po_config
from c3po.train import C3POConfig, Trainer
from chronogem import dataset, envs
from chronogem.agents import RunningNorm
from chronogem.agents.updates import EagerUpdates

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _maze_batch(distances: list[float], goal: np.ndarray) -> dict[str, torch.Tensor]:
    """Maze transitions whose next positions lie ``distances`` (squared) from ``goal`` along x."""
    n = len(distances)
    pos = torch.as_tensor(goal, dtype=torch.float32).repeat(n, 1)
    pos[:, 0] += torch.tensor(distances).sqrt()
    next_obs = torch.cat([pos, torch.as_tensor(goal, dtype=torch.float32).repeat(n, 1)], 1)
    return {"obs": next_obs.clone(), "action": torch.zeros(n, 2), "reward": -torch.tensor(distances),
            "next_obs": next_obs, "terminated": torch.ones(n, dtype=torch.bool)}


def test_relabelled_successes_are_those_at_todays_eps() -> None:
    """Stored as successes at eps 10, transitions at squared distances 0.5, 2, 5 and 20 are relabelled, after
    eps anneals in place to 3, as successes exactly where the distance is below 3; the reward, which does
    not depend on eps, is kept."""
    goal = np.array([50.0, 0.0], np.float32)
    eps = torch.tensor(10.0)
    task = c3po.GoalTask(envs.make("maze"), goal[None], eps)
    distances = [0.5, 2.0, 5.0, 20.0]
    batch = _maze_batch(distances, goal)
    assert task.relabel(batch)["terminated"].tolist() == [True, True, True, False]
    eps.fill_(3.0)  # the curriculum anneals the same tensor
    out = task.relabel(batch)
    assert out["terminated"].tolist() == [d < 3.0 for d in distances]
    torch.testing.assert_close(out["reward"], batch["reward"])
    reward, terminated = task.reward(batch["obs"], batch["action"], batch["next_obs"])
    assert torch.equal(terminated, out["terminated"])  # what a transition collected today would store


def test_an_observation_equal_to_its_goal_stays_equal_under_the_tied_normaliser() -> None:
    """With the goal's columns tied to the observation's, one affine map standardises both halves, so a pose
    equal to its goal gives equal halves, though the goal columns' own statistics differ; untied, it does
    not. The velocity columns keep their own statistics."""
    goals = np.zeros((1, 2), np.float32)
    for env, velocity in ((envs.make("maze"), False), (envs.make("maze"), True)):
        task = c3po.GoalTask(env, goals, torch.tensor(1.0), observe_velocity=velocity)
        d, width = env.obs_dim, task.obs_dim
        assert task.goal_tie() == tuple(range(d + task.velocity_dim)) + tuple(range(d))
        rng = torch.Generator().manual_seed(0)
        data = torch.randn(256, width, generator=rng, dtype=torch.float64)
        data[:, -d:] = 5.0 + 3.0 * data[:, -d:]  # goals elsewhere and wider than the visited positions
        tied, free = RunningNorm(width, tie=task.goal_tie()), RunningNorm(width)
        for norm in (tied, free):
            norm.update(data)
        pose = torch.randn(8, d, generator=rng)
        x = torch.cat([pose, torch.zeros(8, task.velocity_dim), pose], 1)
        z, z_free = tied(x), free(x)
        assert torch.equal(z[:, :d], z[:, -d:])
        assert not torch.allclose(z_free[:, :d], z_free[:, -d:])
        torch.testing.assert_close(z[:, :d], z_free[:, :d])  # the observation's own map is unchanged
    with pytest.raises(ValueError, match="tie must be 3 column indices"):
        RunningNorm(3, tie=(0, 1, 3))


def test_the_goal_task_can_observe_the_velocities_between_positions_and_goal() -> None:
    """Hopper's policy observation with velocities: its 12 body positions, its 6 joint velocities (qvel),
    then the goal; the reward and success read the positions and the goal only, so they equal the
    velocity-free task's."""
    hopper = envs.make("hopper")
    goals = np.random.default_rng(0).normal(size=(10, 12)).astype(np.float32)
    with_v = c3po.GoalTask(hopper, goals, torch.tensor(1.0), observe_velocity=True)
    without = c3po.GoalTask(hopper, goals, torch.tensor(1.0))
    assert with_v.velocity_dim == hopper.velocity_dim == 6 and with_v.obs_dim == 30 and without.obs_dim == 24
    state = jax.jit(lambda k: with_v.reset(k, 4))(jax.random.key(0))
    obs = np.array(with_v.observe(state))
    np.testing.assert_array_equal(obs[:, :12], np.asarray(hopper.observe(state.env)))
    np.testing.assert_array_equal(obs[:, 12:18], np.asarray(state.env.physics["qvel"]))
    np.testing.assert_array_equal(obs[:, 18:], goals[np.asarray(state.goal_index)])
    t_obs = torch.as_tensor(obs)
    np.testing.assert_array_equal(with_v.velocity(t_obs).numpy(), obs[:, 12:18])
    plain = torch.cat([t_obs[:, :12], t_obs[:, 18:]], 1)
    for a, b in zip(with_v.reward(t_obs, None, t_obs), without.reward(plain, None, plain)):
        assert torch.equal(a, b)


TINY_HOPPER = c3po_config(total_env_steps=96, num_envs=8, episode_length=6, batch_size=16, lr=1e-3, hidden=(16, 16),
                         learning_starts=32, buffer_size=200, updates_per_step=1.0, num_train_goals=24,
                         num_eval_goals=8, eval_every=0, log_every=48, checkpoint_every=0, tensorboard=False,
                         observe_velocity=True, relabel_success=True, tie_goal_norm=True)


def test_a_policy_trained_with_every_option_saves_loads_and_is_evaluated_with_its_velocities(tmp_path) -> None:
    """Hopper with the three options: the loop relabels with the task's rule, the normaliser is tied, and
    the saved policy observes velocities: it refuses to act without them, acts like the learner with them,
    and ``evaluate_policy`` (whose evaluator observes velocities) runs it."""
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(40, 12)).astype(np.float32)
    goals = os.path.join(tmp_path, "goals.npz")
    dataset.save_goals(goals, env="hopper", obs=obs, physics={"qpos": np.zeros((40, 6), np.float32)}, method="test",
                       config={}, seed=0, interactions=0)
    trainer = Trainer("hopper", goals, os.path.join(tmp_path, "run"), TINY_HOPPER)
    assert isinstance(trainer.loop.run_updates, EagerUpdates)
    assert trainer.loop.run_updates.relabel == trainer.task.relabel
    assert trainer.sac.obs_norm.tie == trainer.task.goal_tie()
    trainer.run(progress=False)
    assert trainer.updates > 0

    policy = c3po.load_policy(os.path.join(tmp_path, "run"))
    assert policy.velocity_dim == 6 and policy.obs_norm.tie == trainer.task.goal_tie()
    x = trainer.collector.obs[:4]
    pos, goal = trainer.task.split_obs(x)
    with pytest.raises(ValueError, match="observes the env's velocities"):
        policy(pos, goal)
    action = policy(pos, goal, trainer.task.velocity(x))
    torch.testing.assert_close(action, trainer.sac.act(x, deterministic=True))
    eps = np.array([0.1, 1.0, 1e9])
    result = evaluate_policy(policy, trainer.env, trainer.eval_goals, episode_length=4, seeds=(0, 1), eps=eps)
    d = result["min_distance"]
    assert d.shape == (2, 8) and (d >= 0).all() and not np.array_equal(d[0], d[1])  # two seeds, two resets
    # the success curve is the share of goals whose closest approach is under each eps; eps 1e9 takes all
    np.testing.assert_allclose(result["curve"], (d[:, :, None] < eps).mean(axis=1))
    assert (result["curve"][:, -1] == 1.0).all()
    again = evaluate_policy(policy, trainer.env, trainer.eval_goals, episode_length=4, seeds=(1,), eps=eps)
    np.testing.assert_array_equal(again["min_distance"][0], d[1])  # a seed's episodes are reproducible


def test_the_options_are_part_of_a_run_and_cannot_change_on_resume() -> None:
    """A run trained with an option cannot be resumed without it (they change what is learned)."""
    from c3po.config import RESUMABLE_FIELDS

    for name in ("observe_velocity", "relabel_success", "tie_goal_norm"):
        assert name not in RESUMABLE_FIELDS
        with pytest.raises(ValueError, match=name):
            dataclasses.replace(C3POConfig(), **{name: 1})


def test_without_a_gpu_the_cpu_defaults_apply_and_the_help_says_which() -> None:
    """device_config: the paper's defaults on a GPU, CPU_DEFAULTS on top of them on a CPU, given values last;
    `c3po train --help` shows each CPU default beside the paper's."""
    import contextlib
    import io

    from c3po import cli

    paper, cpu = c3po.device_config("cuda"), c3po.device_config("cpu")
    assert paper == C3POConfig() and not paper.observe_velocity
    assert {k: c3po.flat_settings(cpu)[k] for k in c3po.CPU_DEFAULTS} == c3po.CPU_DEFAULTS and cpu.observe_velocity
    assert c3po.device_config("cpu", num_envs=7, observe_velocity=False).num_envs == 7
    assert not c3po.device_config("cpu", observe_velocity=False).observe_velocity
    text = io.StringIO()
    with contextlib.redirect_stdout(text), pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    flat = " ".join(text.getvalue().split())
    assert "(default: 1024; without a GPU: 512)" in flat and "(default: False; without a GPU: True)" in flat
    assert "(default: 1024,1024,1024,1024; without a GPU: 256,256)" in flat  # a setting of the nested SACConfig


def test_settings_by_flat_name_reach_the_nested_sac_config() -> None:
    """One set of SAC fields: a SACConfig name goes to ``config.sac``, a C3PO name stays on the config, an
    unknown name is refused; the saved layout reads back equal and an older flat layout is refused."""
    from c3po.config import config_from_dict

    config = c3po.c3po_config(lr=1e-3, hidden=(8,), num_envs=4, seed=3, buffer_size=64, batch_size=16)
    assert (config.sac.lr, config.sac.hidden, config.sac.seed, config.num_envs) == (1e-3, (8,), 3, 4)
    assert config.sac.gamma == c3po.PAPER_SAC.gamma and not hasattr(config, "lr")
    assert c3po.with_settings(config, lr=2e-3).sac == dataclasses.replace(config.sac, lr=2e-3)
    assert c3po.flat_settings(config)["lr"] == 1e-3 and c3po.flat_settings(config)["num_envs"] == 4
    with pytest.raises(ValueError, match="unknown C3PO setting.*'lrr'"):
        c3po.c3po_config(lrr=1.0)
    with pytest.raises(ValueError, match="num_envs"):  # the replay must hold one vectorised step
        c3po.c3po_config(num_envs=128, buffer_size=64, batch_size=16)
    saved = json.loads(json.dumps(dataclasses.asdict(config)))  # as config.json and checkpoints hold it
    assert config_from_dict(saved) == config
    flat = {**saved.pop("sac"), **saved}
    with pytest.raises(ValueError, match="not a C3POConfig of this layout"):
        config_from_dict(flat)
