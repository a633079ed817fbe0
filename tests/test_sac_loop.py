"""The SAC training loop: the collector's bookkeeping, learning to reach a point in the maze with the jitted
env functions traced a fixed number of times (eagerly on a CPU, in CUDA graphs on a GPU), and the loop's one
host read."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import pytest
import torch

from chronogem import envs
from chronogem.agents import (
    Collector,
    EagerUpdates,
    EnvTask,
    GraphedUpdates,
    SACConfig,
    Task,
    Hooks,
    Loop,
    build_loop,
    evaluate,
    run_loop,
    uniform_policy,
)

SMALL = SACConfig(hidden=(64, 64))

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


TARGET = (58.0, 6.0)  # in the default maze's start room, 10 from the start point (50, 0)


def _distance_reward(obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    return -torch.linalg.norm(next_obs - torch.tensor(TARGET, device=next_obs.device), dim=-1)


class CountingTask(EnvTask):
    """An EnvTask that counts how often JAX traces its reset and step, and whose step blows up the physics
    of every env given a first action coordinate above 2 (outside the maze's bounds, so never by SAC)."""

    def __init__(self, env: envs.Env):
        super().__init__(env, _distance_reward)
        self.traces = {"reset": 0, "step": 0}

    def reset(self, key, num):
        self.traces["reset"] += 1
        return super().reset(key, num)

    def step(self, state, action):
        self.traces["step"] += 1
        nxt = super().step(state, action)
        blown = action[:, 0] > 2.0
        pos = jnp.where(blown[:, None], jnp.nan, nxt.physics["pos"])
        return dataclasses.replace(nxt, physics={"pos": pos}, obs=pos)


def test_collector_truncates_resets_counts_returns_and_drops_diverged() -> None:
    task = CountingTask(envs.make("maze"))
    assert isinstance(task, Task)
    num, length = 5, 3
    collector = Collector(task, num, length, jax.random.key(0))
    start = torch.tensor([50.0, 0.0])
    step = torch.tensor([[0.5, 0.5]]).expand(num, 2)

    def diverge_env_0_at(call: int):
        def policy(obs):
            a = step.clone()
            if call == 1:
                a[0, 0] = 5.0
            return a
        return policy

    rewards = []
    for call in range(2 * length):
        batch = collector.collect(diverge_env_0_at(call))
        for k in ("obs", "action", "reward", "next_obs", "terminated", "truncated", "keep", "done",
                  "episode_done", "episode_return", "episode_length"):
            assert batch[k].shape[0] == num, k
        rewards.append(batch["reward"])
        if call == 1:  # env 0 diverged: not kept, reset, not an episode, no NaN handed out
            assert batch["keep"].tolist() == [False] + [True] * (num - 1)
            assert batch["done"][0] and not batch["episode_done"][0]
            assert torch.isfinite(batch["next_obs"]).all() and torch.isfinite(batch["reward"]).all()
            torch.testing.assert_close(collector.obs[0], start)
        if call == length - 1:  # the others hit the time limit: truncated, not terminated, then reset
            others = slice(1, None)
            assert batch["truncated"][others].all() and not batch["terminated"].any()
            assert batch["episode_done"][others].all() and not batch["episode_done"][0]
            torch.testing.assert_close(batch["next_obs"][others], (start + 1.5).expand(num - 1, 2))
            torch.testing.assert_close(batch["episode_return"][others], sum(rewards)[others])
            assert (batch["episode_length"][others] == length).all()
            torch.testing.assert_close(collector.obs[others], start.expand(num - 1, 2))
        if call == length:  # env 0 restarted at call 2, so it finishes at call 4
            assert not batch["done"].any()
    assert batch["episode_done"].tolist() == [False] + [True] * (num - 1)  # env 0 runs one step behind
    assert collector.diverged.item() == 1
    assert task.traces == {"reset": 2, "step": 1}  # the initial reset and the reset of done envs


# -- learning ------------------------------------------------------------------------------------------

EPISODE = 30
LEARN = dataclasses.replace(SMALL, gamma=0.9, lr=1e-3, init_alpha=0.1, learning_starts=500, updates_per_step=4.0)


@pytest.mark.parametrize("precision", ["tf32", "bf16"])
def test_sac_learns_to_reach_a_point_in_the_maze(precision: str) -> None:
    """Dense reward -||pos - target|| to a point 10 away in the start room. Measured on this CPU: a uniform
    random policy scores about -305 per 30-step episode, the best possible about -30; trained for 6000
    transitions (16 envs, 1500 updates, about 15 s) SAC scored -45 with seed 0 and -53 to -62 with seeds 1-3.
    Under bf16 autocast (the CPU's too) it must learn as well."""
    loop = _learns_to_reach_a_point("cpu", precision)
    assert loop.mode == "eager" and isinstance(loop.run_updates, EagerUpdates)  # a CPU runs eager


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a GPU (run on the device machine)")
@pytest.mark.parametrize("precision", ["tf32", "bf16"])
def test_graphed_training_loop_learns_on_a_gpu(precision: str) -> None:
    """The same task on the GPU, where the loop replays each iteration's updates as one CUDA graph while
    JAX steps the envs (DLPack hand-overs, the collector's own random draws): it must learn as eager does,
    in TF32 and under bf16 autocast."""
    loop = _learns_to_reach_a_point("cuda", precision)
    assert loop.mode == "cuda-graph" and isinstance(loop.run_updates, GraphedUpdates)
    assert sorted(loop.run_updates.graphs) == [4]


def _learns_to_reach_a_point(device: str, precision: str = "tf32") -> Loop:
    task = CountingTask(envs.make("maze"))
    records, settings = [], set()
    torch.manual_seed(0)
    before = torch.get_float32_matmul_precision()
    loop = build_loop(task, dataclasses.replace(LEARN, precision=precision), 16, EPISODE, 6000, torch.device(device), 0)
    assert torch.get_float32_matmul_precision() == before, "building the learner changed a process-wide setting"

    def record(r: dict[str, float], _: Loop) -> None:
        records.append(r["env_steps"])
        settings.add(torch.get_float32_matmul_precision())

    history = run_loop(loop, 6000, progress=False, log_every=1000, hooks=Hooks(on_log=record))
    # the loop holds the learner's precision while it runs (TF32 on a GPU; a CPU's setting untouched), then
    # puts the setting back
    assert settings == {"high" if device == "cuda" else before}
    assert torch.get_float32_matmul_precision() == before
    sac = loop.sac
    assert task.traces == {"reset": 2, "step": 1}, "the training loop retraced the jitted env functions"
    assert [h["env_steps"] for h in history] == records and len(records) == 6 and records[-1] == 6000
    # updates from the first step that starts with 500 transitions in (the 33rd) to the last (the 375th)
    assert history[-1]["updates"] == 4 * (6000 // 16 - math.ceil(500 / 16)) and history[-1]["diverged"] == 0
    assert all(math.isfinite(h["critic_loss"]) for h in history[1:])

    # both policies from the same 64 starts, through one evaluation collector compiled once
    evaluator, key = Collector(task, 64, EPISODE, jax.random.key(123)), jax.random.key(7)
    random_return = evaluate(evaluator, uniform_policy(task.action_low, task.action_high), key).item()
    trained_return = evaluate(evaluator, lambda o: sac.act(o, deterministic=True), key).item()
    assert task.traces == {"reset": 4, "step": 2}  # one more collector, whatever the evaluations
    print(f"mean episode return: random {random_return:.1f}, trained {trained_return:.1f}")
    assert random_return < -250
    assert trained_return > -120
    assert history[-1]["episode_return"] > -150  # the stochastic policy, during training
    return loop


def test_read_back_returns_every_part_by_name_in_one_read() -> None:
    """The one host read of a log interval: parts of any shape and dtype come back flattened, as floats,
    under their names, in order; the host copy is made once (one ``tolist`` of the packed tensor)."""
    from chronogem.agents import read_back

    parts = {"counts": torch.tensor([3.0, 4.0]), "loss": torch.tensor(0.5, dtype=torch.float32),
             "flags": torch.tensor([[True, False]]), "steps": torch.tensor([7], dtype=torch.int64)}
    calls = []
    original = torch.Tensor.tolist

    def counted(self):
        calls.append(self.shape)
        return original(self)

    torch.Tensor.tolist = counted
    try:
        got = read_back(parts)
    finally:
        torch.Tensor.tolist = original
    assert got == {"counts": [3.0, 4.0], "loss": [0.5], "flags": [1.0, 0.0], "steps": [7.0]}
    assert list(got) == list(parts) and calls == [torch.Size([6])]
    assert read_back({}) == {}
