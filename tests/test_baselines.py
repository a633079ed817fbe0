"""RND and SMM: their rewards against closed forms, the budget rule, each baseline end to end on the maze
(goal count, free space, the exact interaction count, traces, determinism, the goal file), and a learning
signal: trained on its reward, RND's final states spread wider than a random walk's with the same budget
and than the same learner's with a zero reward."""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from chronogem import dataset, envs
from chronogem.agents import SACConfig
from chronogem.baselines import (
    RND,
    SMM,
    RandomWalkConfig,
    RNDConfig,
    SkillTask,
    SMMConfig,
    random_walk_goals,
    rnd_goals,
    save_rnd,
    save_smm,
    smm_goals,
    training_steps,
)
from chronogem.baselines.rnd import scaled_reward
from chronogem.baselines.smm import StateFIFO, smm_reward
from chronogem.metrics import coverage


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


SAC_SMALL = SACConfig(hidden=(64, 64), lr=1e-3, gamma=0.95, init_alpha=0.1, learning_starts=512)
RND_SMALL = RNDConfig(num_states=32, episode_length=20, num_envs=16, embedding_dim=32, target_hidden=(64, 64),
                      predictor_hidden=(64, 64), predictor_lr=1e-3, sac=SAC_SMALL, log_every=512)
SMM_SMALL = SMMConfig(num_states=32, episode_length=20, num_envs=16, fifo_episodes=4, sac=SAC_SMALL, log_every=512,
                      density_hparams=(("num_mixtures", 4), ("lr", 1e-2)))


# -- RND's reward -------------------------------------------------------------------------------------------
def test_rnd_reward_is_zero_for_a_perfect_predictor_and_positive_otherwise() -> None:
    torch.manual_seed(0)
    cfg = dataclasses.replace(RND_SMALL, predictor_hidden=RND_SMALL.target_hidden)
    rnd = RND(3, cfg)
    obs = torch.randn(200, 3) * 4 + 10
    rnd.update(obs, torch.ones(200, dtype=torch.bool))
    r = rnd.reward(obs)
    assert r.shape == (200,) and not r.requires_grad and (r > 0).all()
    rnd.predictor.load_state_dict(rnd.target.state_dict())
    assert rnd.reward(obs).abs().max() == 0.0
    assert rnd.update(obs, torch.ones(200, dtype=torch.bool))["predictor_loss"] == 0.0
    assert not any(p.requires_grad for p in rnd.target.parameters())


def test_rnd_reward_is_the_novelty_over_its_running_deviation() -> None:
    """With the predictor frozen (lr 0), the running variance is exactly that of the novelty of every kept
    state as it was rewarded, and the reward is reward_scale * novelty / sqrt(variance)."""
    assert scaled_reward(torch.tensor([1.0, 4.0]), torch.tensor([4.0]), 3.0, eps=0.0).tolist() == [1.5, 6.0]
    torch.manual_seed(0)
    rnd = RND(2, dataclasses.replace(RND_SMALL, predictor_lr=0.0, reward_scale=2.5))
    g = torch.Generator().manual_seed(1)
    seen, novelty = [], []
    for i, n in enumerate([50, 70, 9]):
        obs = torch.randn(n, 2, generator=g) * torch.tensor([3.0, 0.5]) + 2.0 * i
        keep = torch.rand(n, generator=g) < 0.8
        obs = torch.where(keep[:, None], obs, torch.zeros_like(obs))  # what the collector hands over
        rnd.update(obs, keep)
        seen.append(obs[keep])
        novelty.append(rnd.novelty(obs).detach()[keep])  # under the statistics this update left
    seen_np, novelty_np = torch.cat(seen).double().numpy(), torch.cat(novelty).double().numpy()
    np.testing.assert_allclose(rnd.obs_norm.mean.numpy(), seen_np.mean(0), rtol=1e-9)
    np.testing.assert_allclose(rnd.obs_norm.var.numpy(), seen_np.var(0), rtol=1e-9)
    np.testing.assert_allclose(rnd.novelty_norm.var.numpy(), [novelty_np.var()], rtol=1e-5)
    x = torch.randn(16, 2, generator=g) * 5
    expected = 2.5 * rnd.novelty(x).detach().double() / math.sqrt(novelty_np.var() + 1e-8)
    torch.testing.assert_close(rnd.reward(x).double(), expected, rtol=1e-5, atol=0.0)


def test_rnd_rewards_novel_states_more_than_familiar_ones() -> None:
    torch.manual_seed(0)
    rnd = RND(2, dataclasses.replace(RND_SMALL, predictor_steps=2))
    g = torch.Generator().manual_seed(2)
    cluster = lambda n: torch.randn(n, 2, generator=g) * 0.3 + torch.tensor([5.0, -1.0])  # noqa: E731
    keep = torch.ones(256, dtype=torch.bool)
    losses = [rnd.update(cluster(256), keep)["predictor_loss"] for _ in range(300)]
    assert losses[-1] < 0.1 * losses[0]
    familiar = rnd.reward(cluster(500))
    angle = torch.rand(500, generator=g) * 2 * math.pi
    novel = rnd.reward(torch.tensor([5.0, -1.0]) + 2.0 * torch.stack([angle.cos(), angle.sin()], -1))  # ~7 std out
    print(f"RND reward: familiar mean {familiar.mean():.3g} max {familiar.max():.3g}; novel mean {novel.mean():.3g} "
          f"min {novel.min():.3g}")
    assert novel.mean() > 10 * familiar.mean()
    assert torch.quantile(novel, 0.1) > torch.quantile(familiar, 0.9)


# -- SMM's reward -------------------------------------------------------------------------------------------
def _fitted_gaussian_smm(center_decay: float | None) -> tuple[SMM, torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    cfg = dataclasses.replace(SMM_SMALL, density="gaussian", density_hparams=(("lr", 2e-2),), center_decay=center_decay)
    smm = SMM(2, cfg)
    g = torch.Generator().manual_seed(3)
    mean, chol = torch.tensor([10.0, -4.0]), torch.tensor([[3.0, 0.0], [1.5, 0.5]])  # correlated
    for _ in range(200):
        smm.update(mean + torch.randn(16, 2, generator=g) @ chol.T, torch.ones(16, dtype=torch.bool))
    return smm, mean, chol


def test_smm_reward_is_minus_the_log_density_of_the_fitted_gaussian() -> None:
    smm, mean, chol = _fitted_gaussian_smm(center_decay=None)
    q = smm.densities[0]
    # The fitted Gaussian in raw coordinates: x = loc + scale * z, z ~ N(mean, L L^T).
    with torch.no_grad():
        from chronogem.density.gaussian import _cholesky_factor

        mu = q.loc + q.scale * q.mean
        lower = q.scale[:, None] * _cholesky_factor(q.chol_raw)
    fitted = torch.distributions.MultivariateNormal(mu.double(), scale_tril=lower.double())
    np.testing.assert_allclose(mu.numpy(), mean.numpy(), atol=0.6)  # it did fit the visited states
    np.testing.assert_allclose((lower @ lower.T).numpy(), (chol @ chol.T).numpy(), rtol=0.3, atol=0.5)

    g = torch.Generator().manual_seed(4)
    x = mean + torch.randn(400, 2, generator=g) * 6.0
    r = smm.reward(x)
    torch.testing.assert_close(r.double(), -fitted.log_prob(x.double()), rtol=1e-4, atol=1e-4)
    # Closed form: -log q = 0.5 * Mahalanobis^2 + const, so the reward orders states by their distance
    # from the bulk of the visited states, lowest density highest reward.
    diff = torch.linalg.solve_triangular(lower.double(), (x.double() - mu.double())[:, :, None], upper=False)
    maha = (diff[:, :, 0] ** 2).sum(-1)
    order = torch.argsort(maha)
    assert (torch.diff(r.double()[order]) > -1e-6).all()
    assert smm.reward(mu[None] + torch.tensor([[20.0, 0.0]]))[0] > smm.reward(mu[None])[0] + 10


def test_smm_reward_centre_is_the_running_density_nll() -> None:
    centred, _, _ = _fitted_gaussian_smm(center_decay=0.99)
    plain, _, _ = _fitted_gaussian_smm(center_decay=None)
    x = torch.randn(10, 2) * 5
    torch.testing.assert_close(centred.reward(x), plain.reward(x) - centred.baseline)
    assert 2.0 < float(centred.baseline) < 6.0  # the entropy of N(mean, chol chol^T): log(2 pi e * 1.5) = 3.2
    assert float(plain.baseline) == 0.0
    fresh = SMM(2, dataclasses.replace(SMM_SMALL, density="gaussian", density_hparams=()))
    out = fresh.update(torch.randn(16, 2), torch.ones(16, dtype=torch.bool))
    assert out["reward_baseline"] == out["density_nll"]  # the first step takes the NLL itself


def test_smm_with_skills_adds_the_discriminator_term() -> None:
    torch.manual_seed(0)
    smm = SMM(2, dataclasses.replace(SMM_SMALL, num_skills=3, center_decay=None))
    skill = torch.arange(30) % 3
    s = torch.randn(30, 2) + 4.0 * skill[:, None]
    obs = torch.cat([s, torch.nn.functional.one_hot(skill, 3).float()], -1)  # what SkillTask observes
    for _ in range(20):
        out = smm.update(obs, torch.ones(30, dtype=torch.bool))
    assert set(out) == {"density_nll", "discriminator_loss", "reward_baseline"}
    with torch.no_grad():
        log_q = torch.stack([smm.densities[z].log_prob(s[i:i + 1])[0] for i, z in enumerate(skill.tolist())])
        log_d = torch.log_softmax(smm.discriminator(smm.obs_norm(s)), -1)[torch.arange(30), skill]
    torch.testing.assert_close(smm.reward(obs), -log_q + log_d + math.log(3))
    torch.testing.assert_close(smm_reward(log_q, log_d, 3, 2.0, 1.0), 2.0 * (-log_q + log_d + math.log(3) - 1.0))


def test_state_fifo_keeps_the_newest_rows_and_their_flags() -> None:
    fifo = StateFIFO(10, 1)
    for b in range(4):  # 4 batches of 4 rows: wraps around
        ids = torch.arange(4 * b, 4 * b + 4, dtype=torch.float32)
        fifo.add(ids[:, None], ids.long() % 3, ids.long() % 2 == 0)
        assert fifo.filled == min(10, 4 * (b + 1))
    assert fifo.obs[:, 0].tolist() == [10, 11, 12, 13, 14, 15, 6, 7, 8, 9]
    assert fifo.valid.tolist() == [i % 2 == 0 for i in [10, 11, 12, 13, 14, 15, 6, 7, 8, 9]]
    torch.manual_seed(0)
    obs, skill, valid = fifo.sample(2000)
    assert set(obs[:, 0].long().tolist()) == set(range(6, 16))
    assert (skill == obs[:, 0].long() % 3).all() and (valid == (obs[:, 0].long() % 2 == 0)).all()
    young = StateFIFO(10, 1)
    young.add(torch.ones(3, 1), torch.zeros(3, dtype=torch.long), torch.ones(3, dtype=torch.bool))
    assert (young.sample(100)[0] == 1).all()  # never the unwritten slots


def test_skill_task_draws_a_skill_per_episode_and_shows_it() -> None:
    maze = envs.make("maze")
    task = SkillTask(maze, 3, lambda o, a, n: torch.zeros(o.shape[0]))
    state = jax.jit(lambda k: task.reset(k, 300))(jax.random.key(0))
    obs = np.asarray(task.observe(state))
    assert task.obs_dim == obs.shape[1] == 5 and set(np.asarray(state["skill"]).tolist()) == {0, 1, 2}
    np.testing.assert_array_equal(obs[:, 2:].argmax(1), np.asarray(state["skill"]))
    np.testing.assert_array_equal(obs[:, 2:].sum(1), 1.0)
    nxt = task.step(state, jnp.ones((300, 2)))
    np.testing.assert_array_equal(np.asarray(nxt["skill"]), np.asarray(state["skill"]))
    np.testing.assert_allclose(np.asarray(task.observe(nxt))[:, :2], np.asarray(state["env"].obs) + 1.0)


# -- the budget rule ----------------------------------------------------------------------------------------
def test_training_gets_what_the_final_rollout_leaves_in_whole_vectorised_steps() -> None:
    assert training_steps(10, 8, 16, train_steps=1000) == 992  # no budget: train_steps, floored
    assert training_steps(10, 8, 16, train_steps=1000, interactions=1000) == 912  # (1000 - 80) // 16 * 16
    assert training_steps(10, 8, 16, train_steps=1000, interactions=95) == 0  # just the rollout
    with pytest.raises(ValueError, match="does not cover the final rollout"):
        training_steps(10, 8, 16, train_steps=1000, interactions=79)
    with pytest.raises(ValueError, match="must be >= 1"):
        training_steps(10, 0, 16, train_steps=1000)


# -- end to end on the maze ---------------------------------------------------------------------------------
class CountingMaze:
    """The maze with a per-state step counter in its physics, counting how often JAX traces reset/step and
    how many env steps are actually simulated (a host callback from inside the compiled step)."""

    def __init__(self, maze: envs.Env):
        self.maze = maze
        for name in ("name", "obs_dim", "action_dim", "action_low", "action_high", "body_names", "engine",
                     "splits_batch"):
            setattr(self, name, getattr(maze, name))
        self.traces = {"reset": 0, "step": 0}
        self.simulated = 0

    def _count(self, num: int) -> None:
        self.simulated += num

    def reset(self, key: jax.Array, num: int) -> envs.State:
        self.traces["reset"] += 1
        s = self.maze.reset(key, num)
        return envs.State(physics={**s.physics, "steps": jnp.zeros(num, jnp.int32)}, obs=s.obs)

    def step(self, state: envs.State, action: jax.Array) -> envs.State:
        self.traces["step"] += 1
        jax.debug.callback(functools.partial(self._count, state.num))
        s = self.maze.step(envs.State(physics={"pos": state.physics["pos"]}, obs=state.obs), action)
        return envs.State(physics={**s.physics, "steps": state.physics["steps"] + 1}, obs=s.obs)

    def observe(self, state: envs.State) -> jax.Array:
        return state.obs

    def root_xy(self, state: envs.State) -> jax.Array:
        return state.physics["pos"]


METHODS = {"rnd": (RND_SMALL, rnd_goals, save_rnd), "smm": (SMM_SMALL, smm_goals, save_smm)}


@pytest.mark.parametrize("method", list(METHODS))
def test_baseline_on_the_maze_counts_every_step_compiles_once_and_is_reproducible(method, tmp_path) -> None:
    config, goals_fn, save_fn = METHODS[method]
    maze = envs.make("maze")
    counting = CountingMaze(maze)
    budget = 2000  # the rollout takes 32 * 20 = 640, training (2000 - 640) // 16 * 16 = 1360
    state, info = goals_fn(counting, config, interactions=budget, progress=False)
    jax.block_until_ready(state)

    n, t = config.num_states, config.episode_length
    assert state.num == n and state.obs.shape == (n, 2)
    xy = np.asarray(state.obs)
    assert np.isfinite(xy).all() and not np.asarray(maze.in_wall(xy)).any()
    np.testing.assert_array_equal(np.asarray(state.physics["steps"]), t)  # the last state of T-step episodes
    assert info["train_steps"] == 1360 and info["rollout_steps"] == n * t
    assert info["interactions"] == 2000 == counting.simulated == info["train_steps"] + n * t
    assert (info["num_states"], info["horizon"], info["diverged_final"]) == (n, t, 0)
    # the collector's reset and reset of finished envs, the final rollout's reset; one step each
    assert counting.traces == {"reset": 3, "step": 2}, "a JAX function was traced more than once"
    history = info["history"]
    assert [h["env_steps"] for h in history] == [512, 1024, 1360]
    # one update a step from the first step that starts with 512 transitions stored (the 33rd of 85)
    assert history[-1]["updates"] == 1360 // 16 - 512 // 16
    for key in ("final_reward_mean", "final_reward_std", "final_reward_min", "final_reward_max"):
        assert math.isfinite(info[key]), key
    # RND rolls out its final policy; SMM the mixture of its past ones (85 iterations, 8 snapshots)
    assert info["policies_averaged"] == (1 if method == "rnd" else config.policies_averaged)

    again, _ = goals_fn(CountingMaze(maze), config, interactions=budget, progress=False)
    other, _ = goals_fn(CountingMaze(maze), dataclasses.replace(config, seed=1), interactions=budget, progress=False)
    np.testing.assert_array_equal(np.asarray(again.obs), xy)
    assert np.abs(np.asarray(other.obs) - xy).max() > 0.1
    assert len(np.unique(xy, axis=0)) == n  # a stochastic policy: every episode ends elsewhere

    path = os.path.join(tmp_path, f"{method}.npz")
    save_fn(path, "maze", state, config, info)
    goals = dataset.load_goals(path, env="maze")
    assert len(goals) == n and goals.meta["method"] == method and goals.meta["interactions"] == 2000
    assert goals.meta["seed"] == config.seed and goals.meta["config"]["num_states"] == n
    assert goals.meta["config"]["sac"]["hidden"] == [64, 64]
    assert goals.meta["extra"]["train_steps"] == 1360
    np.testing.assert_array_equal(goals.obs.numpy(), xy)
    np.testing.assert_array_equal(goals.physics["pos"].numpy(), np.asarray(state.physics["pos"]))


def test_smm_with_skills_runs_on_the_maze() -> None:
    config = dataclasses.replace(SMM_SMALL, num_skills=4, discriminator_hidden=(32,))
    state, info = smm_goals(envs.make("maze"), config, interactions=2000, progress=False)
    assert state.num == 32 and state.obs.shape == (32, 2)  # env states, without the skill code
    assert sum(info["final_skill_counts"]) == 32 and len(info["final_skill_counts"]) == 4
    assert info["interactions"] == 2000 and "discriminator_loss" in info["history"][-1]


# -- the learning signal ------------------------------------------------------------------------------------
T, N, TRAIN = 32, 128, 8192  # measured on this CPU: about 5 s per run


def _rms(xy: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((xy - xy.mean(0)) ** 2, -1))))


def _cells(xy: np.ndarray) -> int:
    return coverage(xy, (-100.0, 100.0, -100.0, 100.0), 2.0)["occupied"]


@pytest.mark.slow
def test_rnd_and_smm_spread_wider_than_a_random_walk_with_the_same_budget() -> None:
    """The default maze, T = 32, 8192 training steps + the rollout of N = 128 episodes (12288 interactions,
    about 15 s for the three learners here). Measured over seeds 0-7: RND's final states spread 8.4-9.5 (RMS
    distance to their mean) and occupy 77-90 cells of 2 x 2, the random walk with the same 12288 steps (384
    walkers) 4.5-4.7 and 58-68 cells, the same SAC with RND's reward scaled to zero (seeds 0-2) 3.7-5.5 and
    29-50 cells; SMM (seeds 0-5) 13.5-28.5 but only 40-75 cells (it commits to a few far places). At
    T = 64 one SMM seed of three ended against a wall (tests keep seed 0, which spreads at T = 32)."""
    _spread_wider_than_a_random_walk()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a GPU (run on the device machine)")
def test_graphed_rnd_and_smm_spread_wider_than_a_random_walk_on_a_gpu(spy_updates) -> None:
    """The same learning signal on the GPU, where RND's and SMM's SAC replays each iteration's updates, the
    relabelling by the current bonus included, as one CUDA graph between JAX's env steps and the bonus' own
    (eager) updates."""
    from chronogem.agents import GraphedUpdates

    _spread_wider_than_a_random_walk()
    assert len(spy_updates) == 3 and all(isinstance(u, GraphedUpdates) and u.graphs for u in spy_updates)


def _spread_wider_than_a_random_walk() -> None:
    maze = envs.make("maze")
    sac = dataclasses.replace(SAC_SMALL, updates_per_step=1.0)
    common = dict(num_states=N, episode_length=T, sac=sac, log_every=TRAIN // 4)
    budget = TRAIN + N * T
    rnd_cfg = dataclasses.replace(RND_SMALL, **common)
    rnd, info = rnd_goals(maze, rnd_cfg, interactions=budget, progress=False)
    control, _ = rnd_goals(maze, dataclasses.replace(rnd_cfg, reward_scale=0.0), interactions=budget, progress=False)
    smm, smm_info = smm_goals(maze, dataclasses.replace(SMM_SMALL, **common), interactions=budget, progress=False)
    walk, walk_info = random_walk_goals(maze, RandomWalkConfig(horizon=T), interactions=budget)
    assert info["interactions"] == walk_info["interactions"] == budget

    runs = [("rnd", rnd), ("zero reward", control), ("smm", smm), ("random walk", walk)]
    xy = {name: np.asarray(s.obs) for name, s in runs}
    for name, p in xy.items():
        print(f"{name:12s} {len(p):4d} final states: RMS spread {_rms(p):6.2f}, occupied cells {_cells(p)}")
    assert _rms(xy["rnd"]) > 1.5 * _rms(xy["random walk"]) and _rms(xy["rnd"]) > 1.5 * _rms(xy["zero reward"])
    assert _cells(xy["rnd"]) > _cells(xy["random walk"]) > _cells(xy["zero reward"])
    assert _rms(xy["smm"]) > 1.5 * _rms(xy["random walk"])
    # What each learns from: RND's novelty of the states it visits falls as the predictor learns them; the
    # entropy estimate of SMM's visited states (its density's NLL on the FIFO) rises as the policy spreads.
    novelty = [h["novelty"] for h in info["history"]]
    nll = [h["density_nll"] for h in smm_info["history"]]
    print("RND novelty per record", np.round(novelty, 5), "SMM density NLL per record", np.round(nll, 2))
    assert novelty[-1] < 0.5 * novelty[0]
    assert nll[-1] > nll[0] + 1.0


def test_historical_averaging_deals_episodes_to_frozen_past_policies() -> None:
    from chronogem.agents import SAC, SACConfig
    from chronogem.baselines.intrinsic import frozen_policy, mixture_policy

    constant = [lambda obs, c=c: torch.full((obs.shape[0], 1), float(c)) for c in range(3)]
    out = mixture_policy(constant, 10)(torch.zeros(10, 2))
    assert out[:, 0].tolist() == [0.0] * 3 + [1.0] * 4 + [2.0] * 3  # contiguous groups, as equal as possible
    torch.manual_seed(0)
    sac = SAC(2, 1, -np.ones(1, np.float32), np.ones(1, np.float32), SACConfig(hidden=(8,)))
    frozen = frozen_policy(sac)
    obs = torch.randn(5, 2)
    torch.manual_seed(1)
    before = frozen(obs)
    with torch.no_grad():  # the learner moves on; the snapshot must not
        for p in sac.actor.parameters():
            p.add_(1.0)
    torch.manual_seed(1)
    assert torch.equal(frozen(obs), before)
    torch.manual_seed(1)
    assert not torch.equal(sac.act(obs), before)
