"""ChronoGEM's goal sets as gymnasium goal environments (c3po.gym_env), checked by real clients: gymnasium's own
env checker, Stable-Baselines3's, SB3's SAC with HerReplayBuffer; and a shipped C3PO policy succeeds there
on exactly the goals that ``c3po evaluate`` counts."""

from __future__ import annotations

import os
import warnings

import gymnasium
import jax
import numpy as np
import pytest

from c3po import gym_env
from c3po.evaluate import evaluate_policy, make_evaluator
from c3po.policy import load_policy
from c3po.train import goal_split
from c3po.config import c3po_config
from chronogem import dataset, envs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HOPPER_GOALS = os.path.join(ROOT, "benchmarks", "results", "explore_scale_hopper_gpu_tempered_goals.npz")
HOPPER_POLICY = os.path.join(ROOT, "benchmarks", "results", "c3po_cpu", "hopper_chronogem")

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def maze_goals(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A maze goal file: 40 points within 8 of the start (50, 0)."""
    angle = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    obs = np.stack([50 + 8 * np.cos(angle), 8 * np.sin(angle)], 1).astype(np.float32)
    path = str(tmp_path_factory.mktemp("gym") / "maze.npz")
    dataset.save_goals(path, env="maze", obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=40)
    return path


SMALL = dict(num_train_goals=32, num_eval_goals=8, episode_length=20)


def test_gymnasium_and_sb3_check_the_goal_envs(maze_goals: str) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    made = gymnasium.make("c3po.gym_env:chronogem/maze-goal-v0", goals=maze_goals, eps=4.0, **SMALL)  # README's form
    assert isinstance(made.unwrapped, gym_env.GoalEnv) and made.unwrapped.task.eps == 4.0
    for env in (made.unwrapped,
                gym_env.GoalEnv("hopper", HOPPER_GOALS, observe_velocity=True, episode_length=10)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the checkers' notes on unbounded boxes
            gym_check(env, skip_render_check=True)
            sb3_check(env, warn=False)
        obs, info = env.reset(seed=3)
        assert set(obs) == {"observation", "achieved_goal", "desired_goal"} and "goal_index" in info
        batch = np.stack([obs["achieved_goal"]] * 5), np.stack([obs["desired_goal"]] * 5)
        rewards = env.compute_reward(*batch, [{}] * 5)
        assert rewards.shape == (5,) and np.allclose(rewards, rewards[0])


def test_the_reward_and_termination_are_c3pos(maze_goals: str) -> None:
    """On the maze: the reward is minus the squared distance to the goal, the episode ends on success at eps and
    is cut after episode_length steps; the same seed gives the same episode."""
    env = gym_env.GoalEnv("maze", maze_goals, eps=4.0, **SMALL)
    obs, _ = env.reset(seed=0, options={"goal_index": 2})
    goal = obs["desired_goal"]
    np.testing.assert_allclose(env.compute_reward(np.array([51.0, 1.0]), np.array([50.0, 3.0]), {}), -5.0)
    total, steps = 0.0, 0
    for _ in range(SMALL["episode_length"]):
        direction = np.clip(goal - obs["achieved_goal"], -1, 1)
        obs, reward, terminated, truncated, info = env.step(direction)
        np.testing.assert_allclose(reward, -np.sum((obs["achieved_goal"] - goal) ** 2), rtol=1e-5)
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and info["distance"] < 4.0 and steps < SMALL["episode_length"]
    obs2, _ = env.reset(seed=0, options={"goal_index": 2})
    np.testing.assert_array_equal(obs2["observation"], env.reset(seed=0, options={"goal_index": 2})[0]["observation"])


def test_the_vector_env_resets_on_the_next_step(maze_goals: str) -> None:
    vec = gymnasium.make_vec(gym_env.env_id("maze"), num_envs=3, goals=maze_goals, eps=1e-6, **{**SMALL, "episode_length": 4})
    obs, _ = vec.reset(seed=1)
    assert obs["observation"].shape == (3, 2)
    for t in range(5):
        obs, reward, terminated, truncated, info = vec.step(np.zeros((3, 2), np.float32))
        if t == 3:
            assert truncated.all() and not terminated.any()
        if t == 4:  # the step after the end: a fresh start, reward 0
            assert info["restarted"].all() and (reward == 0).all() and not truncated.any()


def test_sb3_sac_with_her_trains_on_the_maze_and_on_hopper(maze_goals: str) -> None:
    """Stable-Baselines3's SAC with HerReplayBuffer runs on both goal envs and logs success (learning is
    measured by the docs, not asserted here)."""
    from stable_baselines3 import SAC, HerReplayBuffer

    for env in (gym_env.GoalEnv("maze", maze_goals, eps=4.0, **SMALL),
                gym_env.GoalEnv("hopper", HOPPER_GOALS, episode_length=16)):
        model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, learning_starts=200,
                    batch_size=64, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu",
                    replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"))
        model.learn(2000)
        assert len(model.ep_success_buffer) > 0 and all(s in (0.0, 1.0) for s in model.ep_success_buffer)


def test_a_shipped_policy_succeeds_in_the_goal_env_as_c3po_evaluate_counts() -> None:
    """The CPU hopper policy on 16 of its held-out goals, from the evaluator's own starts (seed 0): the goal env
    terminates on success at eps 0.25 exactly for the goals whose smallest distance ``c3po evaluate`` finds
    below 0.25, and its episodes' smallest distances are the evaluator's."""
    policy = load_policy(HOPPER_POLICY)
    config = c3po_config(num_train_goals=4096, num_eval_goals=128, seed=0)
    _, held_out, _ = goal_split("hopper", HOPPER_GOALS, config)
    goals = held_out.obs[:16]
    hopper = envs.make("hopper")
    evaluator = make_evaluator(hopper, goals, 128, jax.random.key(0))
    counted = evaluate_policy(policy, hopper, goals, 128, seeds=[0], eps=[0.25, 1.0], evaluator=evaluator)
    evaluator.reset(jax.random.key(0))  # the starts evaluate_policy's seed 0 rolled out from
    starts = evaluator.state.env
    env = gym_env.GoalEnv("hopper", HOPPER_GOALS, eps=0.25, split="eval", observe_velocity=True)
    reached, smallest = [], []
    for i in range(len(goals)):
        start = jax.tree_util.tree_map(lambda x: x[i:i + 1], starts)
        obs, _ = env.reset(options={"goal_index": i, "state": start})
        best = np.inf
        for _ in range(128):
            action, _ = policy.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            best = min(best, info["distance"])
            if terminated or truncated:
                break
        reached.append(terminated), smallest.append(best)
    min_distance = counted["min_distance"][0]
    assert reached == list(min_distance < 0.25)
    assert np.mean(reached) == counted["curve_mean"][0]
    done = np.asarray(reached)  # an episode that ended on success stopped at its first distance below eps
    np.testing.assert_allclose(np.asarray(smallest)[~done], min_distance[~done], rtol=1e-4)
