"""Zero-shot imitation (c3po.imitation, c3po.pursuit) and the experts (c3po.expert); tests/test_render.py holds
the pictures.

Contracts: the forward reward is gymnasium's (by hand, and against gymnasium's own hopper on one MuJoCo C
step); an oracle imitator replaying the expert's actions earns exactly the expert's return; targets are
visited in order; the expert trains, saves and loads; the goal-frame grid has the right size and its red
ghost is where the goal differs; the backend error names what it tried. MJX bodies are hopper only (one
compilation of its single-env step is shared by every test here through the session's compile cache).
"""

from __future__ import annotations

import math
import os
import sys
import types
from typing import Callable

import jax
import numpy as np
import pytest
import torch

from c3po import expert as ex
from c3po import imitation as im
from c3po import pursuit
from chronogem import envs
from chronogem.agents import Actor, PolicyNet, RunningNorm, SACConfig
from c3po_files import backend, hopper, parser, write_policy  # noqa: F401  (fixtures)


# --------------------------------------------------------------------------------------------------------
# The forward reward
# --------------------------------------------------------------------------------------------------------


def _hopper_reward(dt: float = 0.048, scale: float = 0.1) -> ex.ForwardReward:
    return ex.ForwardReward("hopper", ex.gym_reward("hopper"), dt, -np.ones(3), np.ones(3), scale)


def test_forward_reward_by_hand() -> None:
    reward = _hopper_reward()
    qpos = torch.tensor([[0.20, 1.25, 0.00, 0.0, 0.0, 0.0]], dtype=torch.float64)
    next_qpos = torch.tensor([[0.26, 1.20, 0.10, 0.1, -0.2, 0.3]], dtype=torch.float64)
    next_qvel = torch.full((1, 6), 0.5, dtype=torch.float64)
    action = torch.tensor([[0.5, -2.0, 0.3]])  # -2 is clipped to -1, then everything is scaled by 0.1
    terms = reward(qpos, next_qpos, next_qvel, action)
    ctrl = 1e-3 * (0.05**2 + 0.1**2 + 0.03**2)
    assert terms["forward"].item() == pytest.approx(0.06 / 0.048)
    assert terms["ctrl"].item() == pytest.approx(ctrl)
    assert terms["reward"].item() == pytest.approx(0.06 / 0.048 + 1.0 - ctrl)
    assert bool(terms["is_healthy"])

    tilted = next_qpos.clone()
    tilted[0, 2] = 0.3  # torso angle outside (-0.2, 0.2)
    fast = next_qvel.clone()
    fast[0, 4] = 150.0  # a joint velocity outside (-100, 100)
    low = next_qpos.clone()
    low[0, 1] = 0.6  # height below 0.7
    for q, v in ((tilted, next_qvel), (next_qpos, fast), (low, next_qvel)):
        t = reward(qpos, q, v, action)
        assert not bool(t["is_healthy"]) and t["healthy"].item() == 0.0
        assert t["reward"].item() == pytest.approx(0.06 / 0.048 - ctrl)

    cheetah = ex.ForwardReward("halfcheetah", ex.gym_reward("halfcheetah"), 0.05, -np.ones(6), np.ones(6), 1.0)
    q0, q1 = torch.zeros(1, 9), torch.zeros(1, 9)
    q1[0, 0], q1[0, 1] = 0.1, -5.0  # halfcheetah has no health test: any height is fine
    a = torch.full((1, 6), 0.5)
    assert cheetah(q0, q1, torch.zeros(1, 9), a)["reward"].item() == pytest.approx(0.1 / 0.05 - 0.1 * 6 * 0.25)


def test_forward_reward_of_the_env_uses_its_step() -> None:
    env = envs.make("hopper")
    reward = ex.forward_reward(env)
    assert reward.dt == pytest.approx(0.002 * 4 * 6) and reward.action_scale == 0.1
    with pytest.raises(ValueError, match="no gymnasium forward reward for 'maze'"):
        ex.forward_reward(envs.make("maze"))


def test_forward_reward_matches_gymnasium_hopper(monkeypatch: pytest.MonkeyPatch) -> None:
    try:
        import imageio  # noqa: F401
    except ImportError:  # gymnasium's MuJoCo package imports imageio for its video recorder only
        monkeypatch.setitem(sys.modules, "imageio", types.ModuleType("imageio"))
    hopper_v5 = pytest.importorskip("gymnasium.envs.mujoco.hopper_v5")
    gym = hopper_v5.HopperEnv()
    gym.reset(seed=0)
    qpos = gym.init_qpos + np.array([0.1, 0.02, 0.05, -0.1, 0.2, 0.1])
    qvel = np.array([0.5, -0.2, 0.3, 1.0, -1.0, 0.5])
    ctrl = np.array([0.3, -0.5, 0.9])
    gym.set_state(qpos, qvel)
    _, total, _, _, info = gym.step(ctrl)
    data = gym.unwrapped.data
    # Same qpos/qvel/action and gymnasium's own step length: the applied control is the action (scale 1).
    ours = _hopper_reward(dt=gym.dt, scale=1.0)(torch.as_tensor(qpos)[None], torch.as_tensor(data.qpos.copy())[None],
                                                 torch.as_tensor(data.qvel.copy())[None], torch.as_tensor(ctrl)[None])
    assert ours["forward"].item() == pytest.approx(info["reward_forward"], rel=1e-9)
    assert -ours["ctrl"].item() == pytest.approx(info["reward_ctrl"], rel=1e-9)
    assert ours["healthy"].item() == pytest.approx(info["reward_survive"])
    assert ours["reward"].item() == pytest.approx(total, rel=1e-9)


def test_forward_reward_matches_gymnasium_humanoid_up_to_its_contact_cost(monkeypatch: pytest.MonkeyPatch) -> None:
    """Humanoid's forward term follows the centre of mass: ours (MJX kinematics, float32) against
    gymnasium's step on the same state and control; the contact cost is the one term left out."""
    try:
        import imageio  # noqa: F401
    except ImportError:
        monkeypatch.setitem(sys.modules, "imageio", types.ModuleType("imageio"))
    humanoid_v5 = pytest.importorskip("gymnasium.envs.mujoco.humanoid_v5")
    import mujoco

    gym = humanoid_v5.HumanoidEnv()
    gym.reset(seed=0)
    rng = np.random.default_rng(0)
    qpos = gym.init_qpos + np.concatenate([[0.05, -0.03, 0.0], np.zeros(4), rng.uniform(-0.1, 0.1, gym.model.nq - 7)])
    qvel = rng.normal(0.0, 0.3, gym.model.nv)
    ctrl = rng.uniform(-0.4, 0.4, gym.model.nu)
    gym.set_state(qpos, qvel)
    _, total, _, _, info = gym.step(ctrl)
    data = gym.unwrapped.data
    env = envs.make("humanoid")
    # the centre of mass against MuJoCo C's on gymnasium's model
    mujoco.mj_kinematics(gym.unwrapped.model, data)
    mass = gym.unwrapped.model.body_mass
    com_c = (mass[:, None] * data.xipos).sum(0) / mass.sum()
    com_ours = np.asarray(env.center_of_mass(jax.numpy.asarray(data.qpos[None], jax.numpy.float32)))[0]
    assert np.abs(com_ours - com_c).max() < 1e-5
    spec = ex.gym_reward("humanoid")
    reward = ex.ForwardReward("humanoid", spec, gym.dt, env.action_low, env.action_high, 1.0, x_of=ex.com_x(env))
    ours = reward(torch.as_tensor(qpos)[None], torch.as_tensor(data.qpos.copy())[None],
                  torch.as_tensor(data.qvel.copy())[None], torch.as_tensor(ctrl)[None])
    # float32 kinematics (~1e-7 m on a position), divided by a 0.015 s step
    assert ours["forward"].item() == pytest.approx(info["reward_forward"], abs=5e-4)
    assert -ours["ctrl"].item() == pytest.approx(info["reward_ctrl"], rel=1e-6)
    assert ours["healthy"].item() == pytest.approx(info["reward_survive"])
    assert ours["reward"].item() == pytest.approx(total - info["reward_contact"], abs=5e-4)
    with pytest.raises(ValueError, match="centre of mass"):
        ex.ForwardReward("humanoid", spec, gym.dt, env.action_low, env.action_high, 1.0)


# --------------------------------------------------------------------------------------------------------
# Imitation on hopper: an oracle imitator, the expert's task, the expert's training
# --------------------------------------------------------------------------------------------------------


def _fixed_expert(env: envs.Env) -> Callable[[torch.Tensor], torch.Tensor]:
    task = ex.ForwardTask(env)
    w = torch.randn(task.obs_dim, env.action_dim, generator=torch.Generator().manual_seed(0))
    return lambda obs: torch.tanh(obs @ w)


class _Oracle:
    """A 'C3PO policy' that ignores its goals and replays recorded actions, one per call."""

    def __init__(self, actions: np.ndarray):
        self.actions = torch.as_tensor(actions)
        self.calls = 0

    def __call__(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        a = self.actions[self.calls]
        self.calls += 1
        return a[None].expand(obs.shape[0], -1)


def test_oracle_imitation_earns_the_expert_return(hopper: envs.Env) -> None:
    demo = im.expert_trajectory(_fixed_expert(hopper), hopper, steps=60, seed=0)
    assert demo.obs.shape == (61, hopper.obs_dim) and demo.actions.shape == (60, 3) and demo.rewards.shape == (60,)
    assert np.isfinite(demo.rewards).all() and demo.ret == pytest.approx(float(demo.rewards.sum()), rel=1e-6)
    result = im.imitate(_Oracle(demo.actions), hopper, demo, every_n=5, seeds=(0,))
    assert result.returns.shape == (1,)
    assert result.returns[0] == pytest.approx(demo.ret, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(result.pursuit.obs[:, 0], demo.obs, atol=1e-6)
    np.testing.assert_array_equal(result.target_steps, np.arange(5, 61, 5))
    # On the clock only (no eps): target k is pursued during steps 5k .. 5k + 4.
    np.testing.assert_array_equal(result.pursuit.target[:, 0], np.arange(60) // 5)

    # The expert's task sees the same transitions and gives the same rewards (the path SAC trains on).
    task = ex.ForwardTask(hopper, terminate_when_unhealthy=False)
    nq, skip = hopper.mj_model.nq, task.skip
    velocity = np.diff(demo.qpos[:, 0]) / task.reward_fn.dt
    next_obs = np.concatenate([demo.qpos[1:, skip:], demo.qvel[1:], velocity[:, None]], 1)
    reward, terminated = task.reward(torch.zeros(60, task.obs_dim), torch.as_tensor(demo.actions),
                                     torch.as_tensor(next_obs, dtype=torch.float32))
    np.testing.assert_allclose(reward.numpy(), demo.rewards, rtol=1e-5, atol=1e-5)
    assert not terminated.any()
    assert nq - skip + hopper.mj_model.nv + 1 == task.obs_dim

    # One env seed per policy keeps the batch at one state (a batch of two would compile the body again).
    table = im.imitation_table(hopper, [("a", _Oracle(demo.actions)), ("b", _Oracle(demo.actions))], demo, 5,
                               seeds=(0,))
    assert [r["policy"] for r in table["runs"]] == ["a", "b"]
    assert table["imitation_mean"] == pytest.approx(demo.ret, rel=1e-6, abs=1e-6)
    assert table["imitation_std"] == pytest.approx(0.0, abs=1e-6) and table["ratio"] == pytest.approx(1.0)
    assert [(p["policy"], p["runs"]) for p in table["per_policy"]] == [("a", 1), ("b", 1)]
    assert all(p["ratio"] == pytest.approx(1.0) for p in table["per_policy"])
    md = im.table_markdown([table]).splitlines()
    assert [line.split(" | ")[1] for line in md[2:]] == ["a", "b", "all pooled"]  # per policy, then pooled


def test_train_expert_saves_and_loads(hopper: envs.Env, tmp_path: os.PathLike) -> None:
    config = ex.ExpertConfig(total_env_steps=32, num_envs=2, episode_length=8,
                             sac=SACConfig(hidden=(16,), batch_size=8, learning_starts=16, updates_per_step=1.0))
    expert = ex.train_expert(hopper, config, out=str(tmp_path), progress=False)
    loaded = ex.load_expert(str(tmp_path))
    obs = torch.randn(5, ex.ForwardTask(hopper).obs_dim)
    torch.testing.assert_close(loaded(obs), expert(obs))
    assert loaded.meta["env"] == "hopper" and loaded.meta["total_env_steps"] == 32
    # The task terminates on gymnasium's health test: a fallen hopper ends its episode.
    task = ex.ForwardTask(hopper)
    fallen = torch.zeros(1, task.obs_dim)  # height 0 < 0.7
    assert bool(task.reward(fallen, torch.zeros(1, 3), fallen)[1][0])


def test_expert_file_round_trip_without_training(tmp_path: os.PathLike) -> None:
    actor = Actor(12, 3, (8,), -torch.ones(3), torch.ones(3))
    norm = RunningNorm(12)
    norm.update(torch.randn(50, 12) * 3 + 1)
    expert = PolicyNet(actor, norm, True, {"env": "hopper"})
    ex.save_expert(str(tmp_path), expert)
    obs = torch.randn(4, 12)
    torch.testing.assert_close(ex.load_expert(str(tmp_path))(obs), expert(obs))
    with pytest.raises(FileNotFoundError):
        ex.load_expert(str(tmp_path / "missing"))
    (tmp_path / ex.EXPERT_FILE).write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt or unreadable expert"):
        ex.load_expert(str(tmp_path))


def test_one_policy_format_for_experts_and_goal_policies(tmp_path: os.PathLike) -> None:
    """An expert.pt and a policy.pt are one format (chronogem.agents.POLICY_FORMAT) told apart by their kind:
    each loader refuses the other's file by what it holds; both older formats still load, to the same actions."""
    from c3po.policy import load_policy
    from chronogem.agents import POLICY_FORMAT, policy_parts

    actor, norm = Actor(12, 3, (8,), -torch.ones(3), torch.ones(3)), RunningNorm(12)
    norm.update(torch.randn(50, 12) * 3 + 1)
    ex.save_expert(str(tmp_path / "expert"), PolicyNet(actor, norm, True, {"env": "hopper"}))
    saved = torch.load(tmp_path / "expert" / ex.EXPERT_FILE, weights_only=True)
    assert saved["format"] == POLICY_FORMAT and saved["in_dim"] == 12
    with pytest.raises(ValueError, match="not the C3PO policy asked for: it holds a policy of kind 'expert', not 'goal'"):
        load_policy(str(tmp_path / "expert" / ex.EXPERT_FILE))
    goal = Actor(2 * 6, 3, (8,), -torch.ones(3), torch.ones(3))  # obs_dim 6: obs and goal
    write_policy(tmp_path / "policy", envs.make("hopper"))
    with pytest.raises(ValueError, match="not the expert asked for: it holds a policy of kind 'goal'"):
        ex.load_expert(str(tmp_path / "policy" / "policy.pt"))
    obs = torch.randn(4, 12)
    parts = policy_parts(actor, norm, True)  # the expert as the format before the shared one wrote it
    torch.save({"format": "c3po.expert/1", "obs_dim": 12, "action_dim": 3, **parts, "meta": '{"env": "hopper"}'},
               tmp_path / "old_expert.pt")
    old = ex.load_expert(str(tmp_path / "old_expert.pt"))
    torch.testing.assert_close(old(obs), ex.load_expert(str(tmp_path / "expert"))(obs))
    assert old.meta == {"kind": "expert", "env": "hopper"}
    torch.save({"format": "c3po.policy/1", "env": "hopper", "env_overrides": {}, "obs_dim": 6, "action_dim": 3,
                "velocity_dim": 0, **policy_parts(goal, RunningNorm(12), True), "eps": 0.5, "env_steps": 7},
               tmp_path / "old_policy.pt")
    policy = load_policy(str(tmp_path / "old_policy.pt"))
    assert (policy.obs_dim, policy.velocity_dim, policy.meta["env_steps"]) == (6, 0, 7)
    x = torch.randn(4, 6)
    torch.testing.assert_close(policy(x, x), goal.deterministic(torch.cat([x, x], -1)))


# --------------------------------------------------------------------------------------------------------
# Target switching on the maze
# --------------------------------------------------------------------------------------------------------


def _straight_to_goal(obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    return torch.clamp(goal - obs, -1.0, 1.0)


def test_targets_are_visited_in_order_on_the_maze() -> None:
    maze = envs.make("maze")  # starts at (50, 0) in the open start room
    targets = np.array([[52.0, 0.0], [53.0, 2.0], [55.0, 3.0], [55.0, 6.0], [57.0, 6.0]], np.float32)
    run = im.pursue(_straight_to_goal, maze, targets, steps=20, budget=10, eps=1e-4)
    k = run.target[:, 0]
    assert (np.diff(k) >= 0).all() and (np.diff(k) <= 1).all()  # in order, none skipped
    assert set(k) == set(range(len(targets)))
    switched = np.flatnonzero(np.diff(k)) + 1  # the step after each switch
    assert run.reached[switched - 1, 0].all()  # every switch happened because the target was reached
    assert (run.target_min_distance()[0] < 1e-4).all()
    np.testing.assert_allclose(run.obs[-1, 0], targets[-1], atol=1e-5)  # stays on the last one
    assert run.rewards is None and np.isnan(run.returns).all()

    # A policy that never moves switches on the clock: budget steps per target.
    still = im.pursue(lambda o, g: torch.zeros_like(o), maze, targets, steps=20, budget=3, eps=1e-4)
    np.testing.assert_array_equal(still.target[:, 0], np.minimum(np.arange(20) // 3, len(targets) - 1))

    # imitate() on a hand-made demonstration of the same path: every 2nd state is a target.
    path = np.concatenate([[[50.0, 0.0]], np.stack([50.0 + np.arange(1, 11), np.zeros(10)], 1)]).astype(np.float32)
    demo = im.Trajectory(path, path, np.zeros((11, 0)), np.diff(path, axis=0), np.zeros(10))
    result = im.imitate(_straight_to_goal, maze, demo, every_n=2, eps=1e-4, seeds=(0, 1))
    assert result.pursuit.obs.shape == (11, 2, 2)
    np.testing.assert_allclose(result.pursuit.obs[:, 0], path, atol=1e-5)  # keeps pace with the demonstration


# --------------------------------------------------------------------------------------------------------
# `c3po imitate`
# --------------------------------------------------------------------------------------------------------


def _write_chronogem_goals(path: os.PathLike, env: envs.Env) -> None:
    """A hand-made ChronoGEM dataset of 2 final states after 6 steps, with a branching ancestry; the final
    states come from MuJoCo C (an independent replay)."""
    from chronogem.dataset import save_goals
    from chronogem.envs.locomotion import mujoco_rollout
    from chronogem.explorer import Ancestry

    first = [pursuit.starts(env, [s]) for s in (0, 1)]
    physics = {k: np.concatenate([np.asarray(f.physics[k]) for f in first]) for k in first[0].physics}
    obs0 = np.concatenate([np.asarray(f.obs) for f in first])
    parents = np.array([[1, 0], [0, 0], [1, 1], [0, 1], [1, 0], [0, 0]], np.int32)
    actions = np.random.default_rng(0).uniform(-1, 1, (6, 2, env.action_dim)).astype(np.float32)
    anc = Ancestry(None, list(parents), list(actions))  # only lineage and trajectory_actions are used here
    final = np.stack([mujoco_rollout(env, {k: v[anc.lineage(i)[0]][None] for k, v in physics.items()},
                                     anc.trajectory_actions(i)[:, None])[0] for i in range(2)])
    save_goals(str(path), env=env.name, obs=final, physics={"qpos": np.zeros((2, env.mj_model.nq))},
               method="chronogem", config={}, seed=0, interactions=24,
               ancestry={"initial": physics, "initial_obs": obs0, "parents": parents, "actions": actions})


@pytest.mark.filterwarnings("ignore:no mp4 writer")
def test_cli_imitate_end_to_end(hopper: envs.Env, backend: str | None, tmp_path: os.PathLike,
                                capsys: pytest.CaptureFixture) -> None:
    import json

    write_policy(tmp_path / "policy", hopper)
    task = ex.ForwardTask(hopper)
    ex.save_expert(str(tmp_path / "expert"), PolicyNet(
        Actor(task.obs_dim, 3, (16,), -torch.ones(3), torch.ones(3)), RunningNorm(task.obs_dim), True,
        {"env": "hopper", "env_overrides": {}, "total_env_steps": 0}))
    _write_chronogem_goals(tmp_path / "goals.npz", hopper)
    out = tmp_path / "out"
    argv = (f"imitate --env hopper --policy {tmp_path / 'policy'} --expert {tmp_path / 'expert'} --every 5 "
            f"--seeds 1 --steps 20 --goals {tmp_path / 'goals.npz'} --trajectories 2 --goal-every 2 --out {out}")
    args = parser().parse_args(argv.split() + ([] if backend else ["--no-video"]))
    assert args.func(args) == 0
    assert "| hopper |" in capsys.readouterr().out
    report = json.loads((out / "imitation.json").read_text())
    row = report["rows"][0]
    assert row["steps"] == 20 and len(row["runs"]) == 1 and math.isfinite(row["imitation_mean"])
    demo = np.load(out / "expert_trajectory.npz")
    assert row["expert_return"] == pytest.approx(float(demo["rewards"].sum()), rel=1e-5)
    chronogem = report["chronogem"]
    assert [r["index"] for r in chronogem] == [0, 1]
    assert all(r["replay_error"] < 1e-4 for r in chronogem), chronogem  # MJX (float32) against MuJoCo C (float64)
    assert (out / "imitation.md").read_text().startswith("| Environment | Policy | Expert |")
    if backend:
        assert all(os.path.exists(p) for p in report["videos"].values())
        assert all(os.path.exists(r["video"]) for r in chronogem)


def test_cli_imitate_rejects_bad_input(tmp_path: os.PathLike, capsys: pytest.CaptureFixture) -> None:
    cli = parser()
    args = cli.parse_args(f"imitate --env maze --policy {tmp_path} --expert {tmp_path} --out {tmp_path}".split())
    assert args.func(args) == 2 and "no forward reward for env 'maze'" in capsys.readouterr().err
    from c3po.cli import main  # (main turns an input error raised inside the command into the line)

    assert main(f"imitate --env hopper --policy {tmp_path / 'none'} --expert {tmp_path} --out {tmp_path}".split()) == 2
    assert "no C3PO policy" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # --expert and --train-expert-steps exclude each other
        cli.parse_args("imitate --env hopper --policy x --expert y --train-expert-steps 5 --out z".split())


def test_support_diagnostics_closed_form(hopper: envs.Env, tmp_path: os.PathLike) -> None:
    from c3po import imitation_diagnostics as diag

    gen = torch.Generator().manual_seed(0)
    states, goals = torch.randn(7, hopper.obs_dim, generator=gen), torch.randn(11, hopper.obs_dim, generator=gen)
    near = diag.nearest_goal_distance(hopper, states, goals, chunk=3)  # chunks of 3, 3, 3, 2 goals
    brute = torch.stack([torch.stack([((s.reshape(-1, 3) - g.reshape(-1, 3)) ** 2).sum(-1).max() for g in goals]).min()
                         for s in states])
    torch.testing.assert_close(near, brute)
    # A demonstration made of goals is inside the set: every state at distance 0, its heights the goals'.
    demo = pursuit.Trajectory(goals[:4].numpy(), np.zeros((4, 6)), np.zeros((4, 6)), np.zeros((3, 3)), np.zeros(3))
    report = diag.support_report(hopper, demo, {"set": goals, "far": goals + 10.0}, eps=0.25)
    assert report["sets"]["set"]["share_within_eps"] == 1.0 and report["sets"]["set"]["median_nearest_distance"] == 0
    assert report["sets"]["far"]["share_within_eps"] == 0.0
    z = diag.torso_heights(hopper, goals.numpy())
    assert report["demo_height"] == pytest.approx([float(z[:4].min()), float(z[:4].max())])
    assert report["sets"]["set"]["height_max"] == pytest.approx(float(z.max()))
    path = diag.plot_diagnostics(str(tmp_path / "d.png"), hopper, demo, {"set": goals})
    assert os.path.getsize(path) > 0
