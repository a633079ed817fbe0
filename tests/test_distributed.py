"""ChronoGEM over W processes (gloo on 127.0.0.1, W = 2 and 3): the global resampling is the
single-process one, the data-parallel gradient is the gradient of the concatenated batch, and a short
distributed maze run keeps exact counts, identical models and a loadable, replayable dataset.

One spawn per W runs every check (starting JAX and torch in each process is most of the cost); each
process writes what it found to a JSON file that the tests read."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from gloo_ranks import free_port, run_ranks  # tests/gloo_ranks.py

SEED = 7
N, K, T = 48, 4, 5
TINY = dict(density_hparams=(("hidden_features", 16), ("num_layers", 2)), lr=1e-3, batch_size=64)


def _check_resampling(dist, method: str) -> dict:
    """Fixed candidates split over the ranks (each row holds its global index): the survivors that reach
    this rank are its slice of the single-process draw with the same seed and weights."""
    import jax.numpy as jnp

    from chronogem.distributed import gather_scores, my_draws, take_global
    from chronogem.envs import State
    from chronogem.explorer import ExplorerConfig, log_weights, weight_exponent
    from chronogem.explorer.weights import resample

    cfg = ExplorerConfig(num_states=N, branching=K, resampling=method, min_ess_fraction=0.5)
    total, per = N * K, N * K // dist.world
    g = torch.Generator().manual_seed(SEED)
    lp_all = 3 * torch.randn(total, generator=g)
    allowed_all = torch.rand(total, generator=g) > 0.2
    # the single-process reference
    beta = weight_exponent(lp_all, allowed_all, cfg)
    ref = resample(log_weights(lp_all, allowed_all, cfg, beta), N, method, torch.Generator().manual_seed(SEED))
    # the distributed path, as in Explorer.run
    mine = slice(dist.rank * per, (dist.rank + 1) * per)
    lp, valid, allowed = gather_scores(lp_all[mine], torch.ones(per, dtype=torch.bool), allowed_all[mine], dist)
    idx = resample(log_weights(lp, allowed, cfg, weight_exponent(lp, allowed, cfg)), N, method,
                   torch.Generator().manual_seed(SEED))
    ids = jnp.arange(dist.rank * per, (dist.rank + 1) * per, dtype=jnp.int32)
    cands = State(physics={"id": ids, "twice": jnp.stack([ids, 2 * ids], 1).astype(jnp.float32)},
                  obs=ids[:, None].astype(jnp.float32))
    got = take_global(cands, idx, dist)
    count = dist.sum(torch.tensor([got.num]))
    return {
        "same_draw": bool(torch.equal(idx, ref)) and bool(valid.all()),
        "rows_are_my_draws": np.asarray(got.physics["id"]).tolist() == my_draws(ref, dist).tolist(),
        "other_leaves_follow": bool(np.array_equal(np.asarray(got.physics["twice"])[:, 1],
                                                   2 * np.asarray(got.obs)[:, 0])),
        "total_states": int(count[0]),
    }


def _check_gradient(dist) -> dict:
    """The data-parallel step's gradient (and standardisation) equal those of one process on the
    concatenated batch, although the ranks hold different numbers of valid rows."""
    from chronogem import density

    per = 40
    g = torch.Generator().manual_seed(SEED)
    data = torch.randn(per * dist.world, 2, generator=g) * torch.tensor([1.0, 3.0]) + 2.0
    mask = torch.rand(per * dist.world, generator=g) < torch.linspace(0.2, 0.9, per * dist.world)
    data[~mask] = float("nan")  # masked rows may hold anything
    mine = slice(dist.rank * per, (dist.rank + 1) * per)

    def model_and_opt():
        torch.manual_seed(SEED)
        m = density.make("nsf", 2, hidden_features=8, num_layers=2)
        return m, torch.optim.SGD(m.parameters(), lr=0.0)  # lr 0: the step leaves the gradient to read

    ref, ref_opt = model_and_opt()
    ref.set_standardization(data, mask)
    ref_loss = density.fit_step(ref, ref_opt, data, mask)
    par, par_opt = model_and_opt()
    par.set_standardization(data[mine], mask[mine], reduce=dist.sum)
    par_loss = density.fit_step(par, par_opt, data[mine], mask[mine], reduce=dist.sum)
    grads_close = all(torch.allclose(a.grad, b.grad, rtol=1e-4, atol=1e-6)
                      for a, b in zip(ref.parameters(), par.parameters()))
    return {
        "loc_close": bool(torch.allclose(ref.loc, par.loc, rtol=1e-5)),
        "scale_close": bool(torch.allclose(ref.scale, par.scale, rtol=1e-5)),
        "grads_close": grads_close,
        "loss_close": bool(torch.allclose(ref_loss, par_loss, rtol=1e-5)),
        "valid_counts_differ": len(set(dist.gather(mask[mine].sum()[None]).tolist())) > 1,
    }


def _check_run(dist, out: str) -> dict:
    """A short distributed maze ChronoGEM run; rank 0 writes the dataset and replays some lineages."""
    from chronogem import envs
    from chronogem.distributed import parameters_agree
    from chronogem.explorer import Explorer, ExplorerConfig, replay, save_result

    env = envs.make("maze")
    cfg = ExplorerConfig(num_states=N, branching=K, horizon=T, seed=SEED, **TINY)
    ex = Explorer(env, cfg, dist=dist)
    res = ex.run(progress=False)
    found = {"interactions": res.interactions, "agree": parameters_agree(ex.model, dist),
             "num_final": int(res.states.num), "parents_in_range": all(
                 int(np.asarray(p).min()) >= 0 and int(np.asarray(p).max()) < N for p in res.ancestry.parents)}
    if dist.rank == 0:
        save_result(os.path.join(out, "goals.npz"), "maze", res, cfg)
        found["replay_err"] = max(float(np.abs(np.asarray(replay(env, res, i).obs[0]) -
                                               np.asarray(res.states.obs[i])).max()) for i in (0, N // 2, N - 1))
    return found


def _checks(dist, out: str) -> dict:
    return {"resample_multinomial": _check_resampling(dist, "multinomial"),
            "resample_systematic": _check_resampling(dist, "systematic"),
            "gradient": _check_gradient(dist), "run": _check_run(dist, out)}


@pytest.fixture(scope="module", params=[2, pytest.param(3, marks=pytest.mark.slow)], ids=lambda w: f"W={w}")
def runs(request, tmp_path_factory):
    world = request.param
    out = str(tmp_path_factory.mktemp(f"dist{world}"))
    return world, out, run_ranks(_checks, world, out)


def test_global_resampling_is_the_single_process_draw(runs) -> None:
    world, _, found = runs
    for f in found:
        for method in ("multinomial", "systematic"):
            r = f[f"resample_{method}"]
            assert r["same_draw"] and r["rows_are_my_draws"] and r["other_leaves_follow"], (f["rank"], method, r)
            assert r["total_states"] == N


def test_data_parallel_gradient_is_the_concatenated_batch_gradient(runs) -> None:
    for f in runs[2]:
        assert all(f["gradient"].values()), f["gradient"]


def test_distributed_run_counts_agrees_and_writes_one_dataset(runs) -> None:
    from chronogem.dataset import load_goals

    world, out, found = runs
    for f in found:
        r = f["run"]
        assert r["interactions"] == K * N * T
        assert r["agree"] and r["num_final"] == N and r["parents_in_range"]
    assert found[0]["run"]["replay_err"] < 1e-5
    assert sorted(os.listdir(out)) == ["goals.npz"] + [f"rank{r}.json" for r in range(world)]
    goals = load_goals(os.path.join(out, "goals.npz"), env="maze", with_ancestry=True)
    assert goals.obs.shape == (N, 2)
    assert tuple(goals.ancestry["parents"].shape) == (T, N)


def test_uneven_split_is_a_clear_error() -> None:
    from chronogem.distributed import Dist, init, shard

    assert shard(48, None) == 48 and shard(48, Dist(rank=0, world=3)) == 16
    with pytest.raises(ValueError, match="divisible"):
        shard(50, Dist(rank=0, world=3))
    if "WORLD_SIZE" not in os.environ:
        assert init() is None


def test_cli_explore_under_torchrun_writes_once(tmp_path) -> None:
    """`chronogem explore` unchanged under `torchrun --nproc_per_node 2`: rank 0 alone prints and writes."""
    import subprocess
    import sys

    from chronogem.dataset import load_goals

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(free_port()), "-m", "chronogem.cli", "explore", "--env", "maze",
           "--num-states", str(N), "--branching", str(K), "--horizon", str(T), "--fit-epochs", "1",
           "--density", "nsf", "--density-hparams", "hidden_features=16,num_layers=2", "--no-compile-density",
           "--no-progress", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stdout.count("ChronoGEM on maze") == 1 and "on 2 processes" in proc.stdout
    assert sorted(os.listdir(out)) == ["goals.npz", "heatmap.png", "log.jsonl", "run.json", "summary.json"]
    assert json.load(open(out / "summary.json"))["interactions"] == K * N * T
    assert len(load_goals(str(out / "goals.npz"), env="maze")) == N
    assert len(open(out / "log.jsonl").read().splitlines()) == T
