"""C3PO learns on the maze: goals around the start with small toy settings (eagerly and, on a GPU, as one
CUDA graph an iteration), and with the maze's own settings (``envs.spec("maze").c3po``, what `c3po train
--env maze` takes) in the maze's units."""

from __future__ import annotations

import math
import os

import jax
import numpy as np
import pytest
import torch

import c3po
from c3po.config import c3po_config, with_settings
from c3po.train import Trainer
from chronogem import dataset
from chronogem.agents import uniform_policy
from tests.test_c3po import _disc_goals, _goal_file

def _random_and_trained_success(trainer: Trainer, eps: tuple[float, ...]) -> tuple[list, list]:
    """Held-out success at each eps of a uniform random policy and of the trained one, same resets."""
    key = jax.random.key(7)
    random_policy = uniform_policy(trainer.task.action_low, trainer.task.action_high)
    return (trainer.evaluate(key, eps, policy=random_policy)["success"].tolist(),
            trainer.evaluate(key, eps)["success"].tolist())


LEARN = c3po_config(total_env_steps=8000, num_envs=16, episode_length=30, batch_size=256, gamma=0.9, lr=1e-3,
                   hidden=(64, 64), init_alpha=0.1, learning_starts=500, buffer_size=50_000, updates_per_step=4.0,
                   initial_eps=4.0, success_window=64, num_train_goals=128, num_eval_goals=32, eval_every=0,
                   log_every=2000, checkpoint_every=0, reward_scale=0.01, tensorboard=False)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="CUDA graphs need a GPU (run on the device machine)"))])
def test_c3po_learns_to_reach_maze_goals(tmp_path, device: str) -> None:
    """128 training goals uniform within 10 of the start, 32 others for evaluation, episodes of 30 steps
    (a goal 10 away needs at least 8). Success at the fixed threshold eps = 1 (within 1 unit). Measured on
    this CPU: a uniform random policy reaches 3% of the evaluation goals (3-12% with the splits of seeds
    1-3); after 8000 transitions (16 envs,
    about 1900 updates, 13-17 s) the deterministic policy reached all of them with seeds 0-3, and the
    curriculum had annealed eps from 4 to 0.24-0.35. On a GPU the loop replays each iteration's updates
    as one CUDA graph and must learn the same."""
    goals = _goal_file(os.path.join(tmp_path, "goals.npz"))
    trainer = Trainer("maze", goals, os.path.join(tmp_path, "run"), LEARN, device=device)
    assert trainer.loop.mode == ("cuda-graph" if device == "cuda" else "eager")
    history = trainer.run(progress=False)
    random_success, trained_success = _random_and_trained_success(trainer, (1.0, 4.0))
    print(f"success at eps 1 / 4: random {random_success}, trained {trained_success}; "
          f"eps reached {history[-1]['eps']:.3g}, running success {history[-1]['success_rate_running']:.2f}")
    assert random_success[0] <= 0.25
    assert trained_success[0] >= 0.8 and trained_success[1] >= 0.9
    assert history[-1]["eps"] < LEARN.initial_eps and history[-1]["anneals"] > 0  # the curriculum worked
    assert history[-1]["diverged"] == 0 and all(math.isfinite(h["critic_loss"]) for h in history[1:])


def test_the_mazes_own_recipe_learns_to_reach_goals_in_its_units(tmp_path) -> None:
    """The maze's C3PO settings (``envs.spec("maze").c3po`` over the CPU's: the path reward, its scale and
    discount, 3 x 128 at 2 updates a step in bf16, tolerances of 20 / 10 / 5 units, curriculum) with only the sizes
    made small: 16 envs, episodes of 60 steps, goals uniform within 20 units of the start, 24,000 env steps.
    A uniform random policy reaches few of the held-out goals within 5 units; the trained one most of them."""
    obs = _disc_goals(160, radius=20.0)
    goals = os.path.join(tmp_path, "goals.npz")
    dataset.save_goals(goals, env="maze", obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=0)
    recipe = c3po.device_config("cpu", "maze")
    assert (recipe.reward_distance, recipe.reward_scale, recipe.sac.gamma) == ("path", 0.1, 0.9)
    assert (recipe.sac.hidden, recipe.sac.updates_per_step, recipe.sac.precision) == ((128, 128, 128), 2.0, "bf16")
    assert recipe.eval_eps == (400.0, 100.0, 25.0)
    small = with_settings(recipe, total_env_steps=24000, num_envs=16, episode_length=60, num_train_goals=128,
                          num_eval_goals=32, success_window=64.0, learning_starts=1000, buffer_size=50_000,
                          eval_every=0, log_every=3000, checkpoint_every=0, tensorboard=False)
    trainer = Trainer("maze", goals, os.path.join(tmp_path, "run"), small)
    history = trainer.run(progress=False)
    random_success, trained_success = _random_and_trained_success(trainer, (25.0, 100.0))
    print(f"success within 5 / 10 units: random {random_success}, trained {trained_success}; eps "
          f"{history[-1]['eps']:.3g}")
    assert random_success[0] <= 0.25
    assert trained_success[0] >= 0.8 and trained_success[1] >= 0.9


def test_episodes_start_from_goal_states_at_the_share_asked(tmp_path) -> None:
    """GoalTask's starts: at share 1 every reset is a training goal's state (its physics and observation),
    at 0 the env's own reset; a Trainer with start_from_goals trains and evaluates from the reset."""
    from c3po.goals import GoalTask, goal_states
    from chronogem import envs

    env = envs.make("maze")
    goals = dataset.load_goals(_goal_file(os.path.join(tmp_path, "goals.npz")))
    starts = goal_states(env, goals)
    eps = torch.tensor(1.0)
    every = GoalTask(env, goals.obs.numpy(), eps, starts=starts, start_share=1.0).reset(jax.random.key(0), 256)
    pos = torch.tensor(np.asarray(every.env.physics["pos"]))
    assert all(bool((goals.physics["pos"] == p).all(-1).any()) for p in pos)  # each a goal's state
    assert torch.equal(torch.tensor(np.asarray(every.env.obs)), pos)
    none = GoalTask(env, goals.obs.numpy(), eps, starts=starts, start_share=0.0).reset(jax.random.key(0), 256)
    reset = env.reset(jax.random.split(jax.random.key(0))[0], 256)
    assert bool((none.env.physics["pos"] == reset.physics["pos"]).all())
    with pytest.raises(ValueError, match="start_share > 0 needs starts"):
        GoalTask(env, goals.obs.numpy(), eps, start_share=0.5)
    half = GoalTask(env, goals.obs.numpy(), eps, starts=starts, start_share=0.5).reset(jax.random.key(1), 2000)
    moved = float((torch.tensor(np.asarray(half.env.physics["pos"])) != torch.tensor(env.config.start)).any(-1)
                  .float().mean())
    assert 0.4 < moved < 0.6
    config = with_settings(LEARN, total_env_steps=320, start_from_goals=0.5, log_every=160)
    trainer = Trainer("maze", goals.source, os.path.join(tmp_path, "run"), config)
    trainer.run(progress=False)
    assert trainer.env_steps == 320 and trainer.task.start_share == 0.5
