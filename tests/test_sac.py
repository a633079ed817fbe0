"""The generic SAC learner: closed-form checks of its parts, eager == compiled == captured updates, and the
update modes (tests/test_sac_loop.py holds the training loop)."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import warnings

import numpy as np
import pytest
import torch

from chronogem.agents import (
    SAC,
    Actor,
    Critic,
    ReplayBuffer,
    RunningNorm,
    SACConfig,
    EagerUpdates,
    FourierFeatures,
    GraphedUpdates,
    PolicyNet,
    make_updates,
    policy_parts,
    polyak_update,
    resolve_update_mode,
)

SMALL = SACConfig(hidden=(64, 64))
OBS_DIM, ACTION_DIM = 3, 2
LOW, HIGH = np.array([-2.0, 0.0], np.float32), np.array([1.0, 3.0], np.float32)  # asymmetric on purpose


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _batch(n: int = 256, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    low, high = torch.as_tensor(LOW), torch.as_tensor(HIGH)
    return {
        "obs": torch.randn(n, OBS_DIM, generator=g) * 5 + 20,
        "action": low + (high - low) * torch.rand(n, ACTION_DIM, generator=g),
        "reward": torch.randn(n, generator=g),
        "next_obs": torch.randn(n, OBS_DIM, generator=g) * 5 + 20,
        "terminated": torch.rand(n, generator=g) < 0.3,
    }


def _sac(config: SACConfig = SMALL, seed: int = 0) -> SAC:
    torch.manual_seed(seed)
    sac = SAC(OBS_DIM, ACTION_DIM, LOW, HIGH, config)
    sac.obs_norm.update(_batch(seed=seed + 100)["obs"])
    return sac


# -- parts ---------------------------------------------------------------------------------------------


def test_running_norm_matches_numpy_over_batches_and_masks() -> None:
    g = torch.Generator().manual_seed(0)
    norm = RunningNorm(3, clip=4.0)
    x0 = torch.tensor([[1.0, -2.0, 100.0]])
    torch.testing.assert_close(norm(x0), x0.clamp(-4, 4), msg="identity before any update")
    norm.update(torch.zeros(5, 3), mask=torch.zeros(5, dtype=torch.bool))  # an empty merge changes nothing
    torch.testing.assert_close(norm.var, torch.ones(3, dtype=torch.float64))

    kept = []
    for i, n in enumerate([1, 7, 300, 2, 64]):
        x = torch.randn(n, 3, generator=g) * torch.tensor([1.0, 10.0, 0.01]) + torch.tensor([0.0, 50.0, -3.0]) * i
        mask = torch.rand(n, generator=g) < 0.7 if i % 2 else None
        if mask is not None:
            x = torch.where(mask[:, None], x, torch.full_like(x, math.nan))  # dropped rows may be garbage
        norm.update(x, mask)
        kept.append(x if mask is None else x[mask])
    data = torch.cat(kept).double().numpy()
    assert norm.count.item() == len(data)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-9)
    z = norm(torch.as_tensor(data[:10], dtype=torch.float32))
    expected = np.clip((data[:10] - data.mean(0)) / np.sqrt(data.var(0) + norm.eps), -4, 4)
    np.testing.assert_allclose(z.numpy(), expected, rtol=1e-4, atol=1e-4)

    back = RunningNorm(3, clip=4.0)
    back.load_state_dict(norm.state_dict())
    torch.testing.assert_close(back(z), norm(z))


def test_replay_buffer_wraps_around_and_samples_what_it_holds() -> None:
    buf = ReplayBuffer(10, 1, 1)
    ids = torch.arange(23, dtype=torch.float32)
    for start in range(0, 23, 4):  # batches of 4 (the last of 3): wraps around twice
        rows = ids[start:start + 4]
        n = len(rows)
        buf.add(rows[:, None], rows[:, None], rows, rows[:, None] + 0.5, torch.zeros(n, dtype=torch.bool))
    assert buf.size().item() == 10 and buf.offered == 23
    # the ring holds exactly the 10 newest transitions, id i in slot i mod 10
    torch.testing.assert_close(buf.obs[:10, 0], torch.tensor([20, 21, 22, 13, 14, 15, 16, 17, 18, 19.0]))
    s = buf.sample(4000, torch.Generator().manual_seed(0))
    assert set(s["obs"][:, 0].tolist()) == set(range(13, 23))
    torch.testing.assert_close(s["next_obs"], s["obs"] + 0.5)
    torch.testing.assert_close(s["reward"], s["obs"][:, 0])
    assert s["terminated"].dtype == torch.bool
    # its state read oldest first, then written in that order into a smaller ring: the newest 6 survive
    oldest = ReplayBuffer.oldest_first(buf.state_dict())
    assert oldest["obs"][:, 0].tolist() == list(range(13, 23))
    small = ReplayBuffer(6, 1, 1)
    small.load_state_dict(ReplayBuffer.written_in_order({k: v[-6:] for k, v in oldest.items()}, 6, offered=23))
    assert ReplayBuffer.oldest_first(small.state_dict())["obs"][:, 0].tolist() == list(range(17, 23))
    small.add(*(torch.full((1, 1), 99.0),) * 2, torch.full((1,), 99.0), torch.full((1, 1), 99.0),
              torch.zeros(1, dtype=torch.bool))  # overwrites the oldest, 17
    assert sorted(small.obs[:6, 0].tolist()) == [18, 19, 20, 21, 22, 99] and small.offered == 24
    with pytest.raises(ValueError, match="do not fit"):
        ReplayBuffer.written_in_order(oldest, 6, offered=23)


def test_replay_buffer_never_samples_masked_out_transitions() -> None:
    g = torch.Generator().manual_seed(1)
    buf = ReplayBuffer(64, 2, 1)
    kept_ids: list[int] = []
    for b in range(12):  # 12 * 16 offered, ~2/3 kept: the ring wraps
        ids = torch.arange(b * 16, (b + 1) * 16, dtype=torch.float32)
        keep = torch.rand(16, generator=g) < 0.65
        obs = torch.stack([ids, ids], 1)
        obs = torch.where(keep[:, None], obs, torch.full_like(obs, math.nan))  # what diverged physics looks like
        buf.add(obs, ids[:, None], ids, obs, keep.clone(), keep=keep)
        kept_ids += ids[keep].int().tolist()
    assert buf.size().item() == 64
    s = buf.sample(20_000, torch.Generator().manual_seed(2))
    assert torch.isfinite(s["obs"]).all() and torch.isfinite(s["next_obs"]).all() and s["terminated"].all()
    sampled = set(s["obs"][:, 0].int().tolist())
    assert sampled == set(kept_ids[-64:])  # exactly the newest 64 kept, none dropped, none older
    counts = torch.bincount(s["obs"][:, 0].long())[torch.tensor(kept_ids[-64:])].float()
    assert counts.min() > 20_000 / 64 * 0.6  # roughly uniform over what is stored


def test_actor_stays_in_bounds_with_the_closed_form_log_prob() -> None:
    torch.manual_seed(0)
    actor = Actor(OBS_DIM, ACTION_DIM, (64, 64), torch.as_tensor(LOW), torch.as_tensor(HIGH))
    low, high = actor.low, actor.high
    for scale in (1.0, 1e3):  # the second saturates the tanh
        obs = torch.randn(4096, OBS_DIM) * scale
        a, log_prob = actor(obs)
        assert a.shape == (4096, ACTION_DIM) and log_prob.shape == (4096,)
        assert ((a >= low) & (a <= high)).all() and torch.isfinite(log_prob).all()
        d = actor.deterministic(obs)
        assert ((d >= low) & (d <= high)).all()

    # Density of a = center + scale * tanh(u), u ~ N(mean, std), by inverting the squashing.
    obs = torch.randn(512, OBS_DIM) * 0.3
    a, log_prob = actor(obs)
    mean, log_std = actor._mean_log_std(obs)
    assert (log_std >= -5).all() and (log_std <= 2).all()
    y = ((a - actor.center) / actor.scale).double()
    u = torch.atanh(y)
    normal = torch.distributions.Normal(mean.double(), log_std.exp().double())
    expected = (normal.log_prob(u) - torch.log(actor.scale.double() * (1 - y**2))).sum(-1)
    ok = (y.abs() < 0.999).all(-1)  # atanh loses precision near the bounds
    assert ok.float().mean() > 0.9
    torch.testing.assert_close(log_prob.double()[ok], expected[ok], rtol=1e-3, atol=1e-3)


def test_critic_twins_are_independent() -> None:
    torch.manual_seed(0)
    critic = Critic(OBS_DIM, ACTION_DIM, (64, 64))
    b = _batch(32)
    q1, q2 = critic(b["obs"], b["action"])
    assert q1.shape == q2.shape == (32,) and not torch.allclose(q1, q2)
    q1.sum().backward()
    for name, p in critic.named_parameters():  # Q1's loss moves Q1's weights (member 0) only
        assert p.grad[0].abs().sum() > 0 and p.grad[1].abs().sum() == 0, name


def test_polyak_update_closed_form() -> None:
    torch.manual_seed(0)
    online, target = Critic(OBS_DIM, ACTION_DIM, (8,)), Critic(OBS_DIM, ACTION_DIM, (8,))
    before = [t.detach().clone() for t in target.parameters()]
    polyak_update(target, online, 0.05)
    for t, p, t0 in zip(target.parameters(), online.parameters(), before):
        torch.testing.assert_close(t, 0.95 * t0 + 0.05 * p)


def test_update_moves_every_parameter_and_targets_by_polyak() -> None:
    sac = _sac(dataclasses.replace(SMALL, tau=0.01))
    target_before = [t.detach().clone() for t in sac.target_critic.parameters()]
    params = {f"actor.{n}": p for n, p in sac.actor.named_parameters()}
    params |= {f"critic.{n}": p for n, p in sac.critic.named_parameters()}
    params["log_alpha"] = sac.log_alpha
    before = {n: p.detach().clone() for n, p in params.items()}
    out = sac.update(_batch())

    assert set(out) == {"critic_loss", "actor_loss", "alpha_loss", "alpha", "q", "entropy"}
    for k, v in out.items():
        assert isinstance(v, torch.Tensor) and v.shape == () and torch.isfinite(v) and not v.requires_grad, k
    for n, p in params.items():
        assert p.grad is not None and torch.isfinite(p.grad).all(), n
        assert p.grad.abs().sum() > 0, f"no gradient reaches {n}"
        assert not torch.equal(p.detach(), before[n]), f"{n} did not move"
    for t, p, t0 in zip(sac.target_critic.parameters(), sac.critic.parameters(), target_before):
        torch.testing.assert_close(t, 0.99 * t0 + 0.01 * p.detach())
    assert not any(p.requires_grad for p in sac.target_critic.parameters())


def test_bf16_runs_the_updates_products_in_bf16_on_a_cpu_and_keeps_float32_state() -> None:
    """precision "bf16" autocasts the update on a CPU as on a GPU: the layers' products come out in bf16,
    the weights, optimiser moments and losses stay float32, and one step lands close to float32's (bf16
    keeps 8 bits of mantissa: a relative error of about 2^-8 per product)."""
    full, half = _sac(), _sac(dataclasses.replace(SMALL, precision="bf16"))
    seen: dict[str, set[torch.dtype]] = {"critic": set(), "actor": set()}
    for name, net in (("critic", half.critic.net[0]), ("actor", half.actor.net[0])):
        net.register_forward_hook(lambda _m, _i, out, name=name: seen[name].add(out.dtype))
    batch = _batch()
    torch.manual_seed(5)
    out_full = full.update(batch)
    torch.manual_seed(5)
    out_half = half.update(batch)
    assert seen == {"critic": {torch.bfloat16}, "actor": {torch.bfloat16}}
    assert all(v.dtype == torch.float32 for v in out_half.values())
    assert all(p.dtype == torch.float32 for p in [*half.actor.parameters(), *half.critic.parameters()])
    moments = [t for state in half.critic_optimizer.state.values() for t in state.values() if t.ndim]
    assert moments and all(t.dtype == torch.float32 for t in moments)
    for k in ("critic_loss", "q", "entropy"):
        torch.testing.assert_close(out_half[k], out_full[k], rtol=0.05, atol=0.05, msg=k)
    for p, q in zip(full.critic.parameters(), half.critic.parameters()):
        torch.testing.assert_close(q, p, rtol=0.0, atol=1e-3)  # Adam's first step moves each weight by lr
    with torch.no_grad():
        torch.testing.assert_close(half.act(batch["obs"], deterministic=True),
                                   full.act(batch["obs"], deterministic=True), rtol=0.0, atol=0.05)


def test_bf16_on_a_cpu_without_native_bf16_products_warns(monkeypatch) -> None:
    from chronogem.agents import learner

    bf16 = dataclasses.replace(SMALL, precision="bf16")
    monkeypatch.setattr(learner, "cpu_has_bf16", lambda: False)
    with pytest.warns(UserWarning, match="without AVX512-BF16 or AMX.*precision tf32"):
        _sac(bf16)
    monkeypatch.setattr(learner, "cpu_has_bf16", lambda: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _sac(bf16)
        _sac(dataclasses.replace(SMALL, precision="tf32"))


def test_critic_target_bootstraps_through_truncation_but_not_termination() -> None:
    """The critic loss of ``update`` against the closed-form target, recomputed with the same noise."""
    cfg = dataclasses.replace(SMALL, gamma=0.9, init_alpha=0.3)
    sac = _sac(cfg)
    before = copy.deepcopy(sac)  # the networks as the update found them
    b = _batch()
    torch.manual_seed(7)
    out = sac.update(b)
    torch.manual_seed(7)  # the target's action noise is the first draw in update
    with torch.no_grad():
        next_a, next_lp = before.actor(before.normalize(b["next_obs"]))
        tq = torch.minimum(*before.target_critic(before.normalize(b["next_obs"]), next_a))
        y = b["reward"] + 0.9 * (~b["terminated"]).float() * (tq - 0.3 * next_lp)
        q1, q2 = before.critic(before.normalize(b["obs"]), b["action"])
    expected = 0.5 * ((q1 - y) ** 2).mean() + 0.5 * ((q2 - y) ** 2).mean()
    torch.testing.assert_close(out["critic_loss"], expected)
    # terminated rows really differ from what bootstrapping would give
    assert b["terminated"].any() and (tq - 0.3 * next_lp)[b["terminated"]].abs().min() > 0


def test_losses_match_their_closed_forms_on_hand_made_numbers() -> None:
    """Each loss of chronogem.agents.losses on numbers small enough to do by hand, and the gradients that
    make it what SAC needs: the temperature rises when the policy's entropy is below the target."""
    from chronogem.agents import actor_loss, alpha_loss, critic_loss, critic_target

    reward, terminated = torch.tensor([1.0, -2.0]), torch.tensor([False, True])
    nq1, nq2, nlp = torch.tensor([3.0, 5.0]), torch.tensor([4.0, 1.0]), torch.tensor([-1.0, 2.0])
    y = critic_target(reward, terminated, nq1, nq2, nlp, torch.tensor(0.5), 0.9)
    # row 0: 1 + 0.9 * (min(3, 4) - 0.5 * -1) = 1 + 0.9 * 3.5 = 4.15; row 1 terminated: -2
    torch.testing.assert_close(y, torch.tensor([4.15, -2.0]))
    q1, q2 = torch.tensor([4.0, 0.0]), torch.tensor([5.0, -1.0])
    # ((4 - 4.15)^2 + (0 + 2)^2) / 2 / 2 + ((5 - 4.15)^2 + (-1 + 2)^2) / 2 / 2
    expected = 0.5 * (0.0225 + 4.0) / 2 + 0.5 * (0.7225 + 1.0) / 2
    torch.testing.assert_close(critic_loss(q1, q2, y), torch.tensor(expected))
    lp = torch.tensor([-1.0, 0.5], requires_grad=True)
    a_loss = actor_loss(lp, torch.tensor([2.0, 1.0]), torch.tensor([1.5, 3.0]), torch.tensor(0.2))
    torch.testing.assert_close(a_loss, torch.tensor(((0.2 * -1.0 - 1.5) + (0.2 * 0.5 - 1.0)) / 2))
    a_loss.backward()
    torch.testing.assert_close(lp.grad, torch.tensor([0.1, 0.1]))  # d/d log pi = alpha / batch
    log_alpha = torch.tensor(0.3, requires_grad=True)
    low_entropy = torch.tensor([1.0, 2.0])  # log pi: entropy -1.5, below the target entropy -1
    loss = alpha_loss(log_alpha, low_entropy, target_entropy=-1.0)
    torch.testing.assert_close(loss, -(0.3 * torch.tensor([0.0, 1.0])).mean())
    loss.backward()
    assert log_alpha.grad < 0  # gradient descent raises alpha
    log_alpha.grad = None
    alpha_loss(log_alpha, torch.tensor([-3.0, -2.0]), target_entropy=-1.0).backward()  # entropy 2.5
    assert log_alpha.grad > 0  # entropy above the target: alpha falls


def test_state_dict_round_trip_resumes_identically(tmp_path) -> None:
    sac = _sac()
    for seed in range(3):
        sac.update(_batch(seed=seed))
    path = os.path.join(tmp_path, "sac.pt")
    torch.save(sac.state_dict(), path)
    back = SAC(OBS_DIM, ACTION_DIM, LOW, HIGH, SMALL)
    back.load_state_dict(torch.load(path))
    obs = _batch(seed=9)["obs"]
    torch.testing.assert_close(back.act(obs, deterministic=True), sac.act(obs, deterministic=True))
    torch.testing.assert_close(back.alpha, sac.alpha)
    outs = []
    for learner in (sac, back):  # optimiser moments and target critics came back too
        torch.manual_seed(3)
        outs.append(learner.update(_batch(seed=4)))
    for k in outs[0]:
        torch.testing.assert_close(outs[1][k], outs[0][k], msg=k)


def test_the_policy_artefact_acts_as_its_learner_and_round_trips_through_its_parts() -> None:
    """``PolicyNet`` (goal policies, experts, RND's and SMM's frozen snapshots): a frozen copy acts as the
    learner does (deterministic: the squashed mean; stochastic: the same draw from the same seed), stays
    as it was when the learner moves on, and comes back equal from ``policy_parts``; parts of another
    shape are refused by name."""
    sac = _sac()
    obs = _batch(32, seed=5)["obs"]
    frozen, sampled = PolicyNet.of(sac), PolicyNet.of(sac, deterministic=False)
    torch.testing.assert_close(frozen(obs), sac.act(obs, deterministic=True), rtol=0, atol=0)
    torch.manual_seed(3)
    a = sampled(obs)
    torch.manual_seed(3)
    torch.testing.assert_close(a, sac.act(obs), rtol=0, atol=0)
    before = frozen(obs)
    sac.update(_batch())
    assert not torch.equal(sac.act(obs, deterministic=True), before)
    torch.testing.assert_close(frozen(obs), before, rtol=0, atol=0)
    parts = policy_parts(frozen.actor, frozen.obs_norm, frozen.normalize_obs)
    again = PolicyNet.from_parts(OBS_DIM, ACTION_DIM, parts, {"env": "test"})
    torch.testing.assert_close(again(obs), before, rtol=0, atol=0)
    assert again.meta == {"env": "test"} and again(obs[0]).shape == (ACTION_DIM,)
    with pytest.raises(ValueError, match="corrupt policy .RuntimeError"):
        PolicyNet.from_parts(OBS_DIM + 1, ACTION_DIM, parts)


def test_fourier_features_closed_form_and_through_the_learner_and_its_policy_file() -> None:
    """[x, sin(2 pi x B), cos(2 pi x B)] with one B for every instance (the actor's and the critics' agree);
    a learner with them updates, and its policy comes back from its parts with the same features and
    actions; parts without the key (files from before the features) build a policy without them."""
    feats = FourierFeatures(OBS_DIM, 5, 2.0)
    zero = feats(torch.zeros(4, OBS_DIM))
    torch.testing.assert_close(zero, torch.cat([torch.zeros(4, OBS_DIM + 5), torch.ones(4, 5)], -1))
    x = _batch(16)["obs"]
    angle = 2 * math.pi * x.double() @ feats.B.double()
    torch.testing.assert_close(feats(x).double(), torch.cat([x.double(), angle.sin(), angle.cos()], -1),
                               rtol=0, atol=1e-3)
    assert torch.equal(FourierFeatures(OBS_DIM, 5, 2.0).B, feats.B) and feats.out_dim == OBS_DIM + 10
    assert 1.0 < float(FourierFeatures(4, 4096, 2.0).B.std()) < 3.0
    config = dataclasses.replace(SMALL, fourier_features=8, fourier_scale=2.0)
    sac = _sac(config)
    assert sac.actor.net[0].in_features == OBS_DIM + 16
    assert torch.equal(sac.actor.features.B, sac.critic.features.B)
    losses = sac.update(_batch())
    assert all(bool(torch.isfinite(v)) for v in losses.values())
    parts = policy_parts(sac.actor, sac.obs_norm, True)
    assert parts["fourier"] == (8, 2.0)
    again = PolicyNet.from_parts(OBS_DIM, ACTION_DIM, parts)
    torch.testing.assert_close(again(x), sac.act(x, deterministic=True), rtol=0, atol=0)
    plain = policy_parts(_sac().actor, _sac().obs_norm, True)
    del plain["fourier"]
    assert isinstance(PolicyNet.from_parts(OBS_DIM, ACTION_DIM, plain).actor.features, torch.nn.Identity)
    for bad in ({"fourier_features": -1}, {"fourier_scale": 0.0}, {"fourier_features": 2.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SACConfig(**bad)


def test_compiled_update_matches_eager() -> None:
    """torch.compile of the whole update (graph breaks at the backward passes, compiled optimiser steps,
    in-place Polyak) gives eager's losses and parameters. Measured on this 2-core CPU: 45-65 s with a cold
    inductor cache (its C++ code generation), under 10 s once the cache is warm."""
    import torch._inductor.config

    eager, compiled = _sac(), _sac()
    step = compiled.compiled_update()
    assert compiled.compiled_update() is step  # built once
    batch = _batch()
    for _ in range(2):  # the second step also checks the optimiser state the first one left
        torch.manual_seed(5)
        out_eager = eager.update(batch)
        torch.manual_seed(5)
        with torch._inductor.config.patch(fallback_random=True):  # inductor draws eager's random numbers
            out_compiled = step(batch)
        for k in out_eager:
            torch.testing.assert_close(out_compiled[k], out_eager[k], rtol=1e-4, atol=1e-5, msg=k)
    for (n, p), q in zip(eager.actor.named_parameters(), compiled.actor.parameters()):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5, msg=n)
    for t, u in zip(eager.target_critic.parameters(), compiled.target_critic.parameters()):
        torch.testing.assert_close(u, t, rtol=1e-4, atol=1e-5)


def test_autotune_reaches_inductor_on_a_gpu_only(monkeypatch) -> None:
    """``SACConfig.autotune`` compiles the update with inductor's max_autotune on a GPU (the option
    c3po_speed measured), and changes nothing on a CPU, where there are no triton templates to time."""
    calls: list[dict] = []
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: calls.append(kwargs) or fn)
    _sac(dataclasses.replace(SMALL, autotune=True)).compiled_update()
    gpu = _sac(dataclasses.replace(SMALL, autotune=True))
    gpu.device = torch.device("cuda")  # only compiled_update's choice is exercised: nothing runs there
    gpu.compiled_update()
    _sac().compiled_update()
    assert calls == [{"mode": None}, {"options": {"max_autotune": True}}, {"mode": None}]
    with pytest.raises(ValueError, match="autotune"):
        dataclasses.replace(SMALL, autotune=1)


def test_update_modes_are_checked_and_resolved_per_device() -> None:
    with pytest.raises(ValueError, match="update_mode"):
        dataclasses.replace(SMALL, update_mode="graphs")
    with pytest.raises(ValueError, match="update mode"):
        resolve_update_mode("graphs", torch.device("cpu"))
    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    assert [resolve_update_mode(m, cpu) for m in ("auto", "compile", "cuda-graph")] == ["eager"] * 3
    assert resolve_update_mode("auto", gpu) == "cuda-graph"
    assert resolve_update_mode("auto", gpu, data_parallel=True) == "eager"
    with pytest.raises(ValueError, match="several processes"):
        resolve_update_mode("cuda-graph", gpu, data_parallel=True)
    sac = _sac()
    buffer = ReplayBuffer(64, OBS_DIM, ACTION_DIM)
    with pytest.raises(ValueError, match="GPU"):
        make_updates(sac, buffer, 8, None, "cuda-graph")
    assert isinstance(make_updates(sac, buffer, 8, None, "eager"), EagerUpdates)
    with pytest.raises(ValueError, match="update_mode"):
        from c3po.config import c3po_config

        c3po_config(update_mode="cudagraph")


def _filled(device: str, seed: int = 0) -> tuple[SAC, ReplayBuffer, torch.Generator]:
    """A learner and a buffer holding 512 transitions, built identically for every ``seed``."""
    torch.manual_seed(0)
    sac = SAC(OBS_DIM, ACTION_DIM, LOW, HIGH, SMALL, device=device)
    sac.obs_norm.update(_batch(seed=100)["obs"].to(device))
    buffer = ReplayBuffer(1024, OBS_DIM, ACTION_DIM, device)
    for i in range(2):
        b = {k: v.to(device) for k, v in _batch(seed=i).items()}
        buffer.add(b["obs"], b["action"], b["reward"], b["next_obs"], b["terminated"])
    return sac, buffer, torch.Generator(device=device).manual_seed(seed)


def test_eager_updates_sample_the_buffer_and_relabel_each_minibatch() -> None:
    """n updates draw n minibatches from the generator, each rewritten by ``relabel`` before its update:
    the same as sampling and updating by hand."""
    seen = []

    def relabel(batch):
        seen.append(batch["obs"].shape)
        return {**batch, "reward": torch.zeros_like(batch["reward"])}

    (a, buf_a, gen_a), (b, buf_b, gen_b) = _filled("cpu"), _filled("cpu")
    torch.manual_seed(3)
    out = make_updates(a, buf_a, 32, gen_a, "eager", relabel)(3)
    torch.manual_seed(3)
    for _ in range(3):
        ref = b.update({**buf_b.sample(32, gen_b), "reward": torch.zeros(32)})
    assert seen == [(32, OBS_DIM)] * 3
    for k in ref:
        torch.testing.assert_close(out[k], ref[k], msg=k)
    for p, q in zip(a.critic.parameters(), b.critic.parameters()):
        torch.testing.assert_close(p, q)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a GPU (run on the device machine)")
@pytest.mark.parametrize("mode", ["cuda-graph", "cuda-graph-compiled"])
def test_graphed_updates_match_eager_on_a_gpu(mode: str) -> None:
    """Blocks of updates captured in one CUDA graph, replay sampling and relabelling included, compute
    eager's steps: the same losses and parameters over warm-up, capture and replays, blocks of 3 and single
    updates mixed (the graphs draw from the same generator states as eager)."""
    import torch._inductor.config

    def relabel(batch):
        return {**batch, "reward": batch["reward"] * 0.5}

    (eager, buf_e, gen_e), (graphed, buf_g, gen_g) = _filled("cuda"), _filled("cuda")
    run_e = make_updates(eager, buf_e, 64, gen_e, "eager", relabel)
    run_g = make_updates(graphed, buf_g, 64, gen_g, mode, relabel, block=3)
    assert isinstance(run_g, GraphedUpdates)
    with torch._inductor.config.patch(fallback_random=True):
        for i, n in enumerate([3, 3, 3, 3, 4, 1, 3]):  # 3 warm-up calls, then captures and replays
            for gen in (gen_e, gen_g):
                gen.manual_seed(20 + i)
            torch.manual_seed(10 + i)
            out_e = run_e(n)
            torch.manual_seed(10 + i)
            out_g = run_g(n)
            for k in out_e:
                torch.testing.assert_close(out_g[k], out_e[k].float(), rtol=1e-4, atol=1e-5, msg=f"{i} {k}")
    assert sorted(run_g.graphs) == [1, 3] and run_g.calls == 7
    for (n, p), q in zip(eager.actor.named_parameters(), graphed.actor.parameters()):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5, msg=n)
    for t, u in zip(eager.target_critic.parameters(), graphed.target_critic.parameters()):
        torch.testing.assert_close(u, t, rtol=1e-4, atol=1e-5)


# -- collection ----------------------------------------------------------------------------------------
