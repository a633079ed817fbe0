"""Goal datasets on disk and the `chronogem explore` command."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from chronogem import cpu_threads, dataset
from chronogem.cli import main
from chronogem.options import field_docs
from chronogem.explorer import ExplorerConfig


def _write(path: str, env: str = "maze", n: int = 300) -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 2)).astype(np.float32)
    dataset.save_goals(path, env=env, obs=obs, physics={"pos": obs}, method="test", config={"a": 1}, seed=4,
                       interactions=1234, env_overrides={"start_noise": 0.5},
                       ancestry={"initial": {"pos": obs}, "initial_obs": obs,
                                 "parents": np.zeros((3, n), np.int32), "actions": np.zeros((3, n, 2))})


def test_round_trip(tmp_path) -> None:
    path = os.path.join(tmp_path, "goals.npz")
    _write(path)
    g = dataset.load_goals(path, env="maze", with_ancestry=True)
    assert isinstance(g.obs, torch.Tensor) and g.obs.shape == (300, 2) and len(g) == 300
    torch.testing.assert_close(g.physics["pos"], g.obs)
    assert g.meta["env"] == "maze" and g.meta["seed"] == 4 and g.meta["interactions"] == 1234
    assert g.meta["env_overrides"] == {"start_noise": 0.5} and "torch" in g.meta["versions"]
    assert g.ancestry["parents"].shape == (3, 300)
    train, ev = dataset.split(g, num_train=200, num_eval=50, seed=1)
    assert len(train) == 200 and len(ev) == 50
    both = torch.cat([train.obs, ev.obs])
    assert torch.unique(both, dim=0).shape[0] == 250  # disjoint
    with pytest.raises(ValueError, match="cannot split"):
        dataset.split(g, num_train=300, num_eval=1)


def test_split_draws_distinct_goals_from_a_set_with_copies() -> None:
    """Resampling leaves exact copies: the split draws from the distinct states only, so no goal appears
    twice and no evaluation goal copies a training goal."""
    distinct = torch.randn(100, 3)
    obs = distinct[torch.randint(0, 100, (400,), generator=torch.Generator().manual_seed(0))]
    kept = dataset.distinct_rows(obs)
    assert len(kept) == torch.unique(obs, dim=0).shape[0] and torch.equal(kept, kept.sort().values)
    goals = dataset.GoalSet(obs, {"pos": obs}, {"env": "maze"})
    train, ev = dataset.split(goals, num_train=len(kept) - 10, num_eval=10)
    both = torch.cat([train.obs, ev.obs])
    assert torch.unique(both, dim=0).shape[0] == len(kept)
    with pytest.raises(ValueError, match=f"cannot split {len(kept)} distinct goals \\(of 400\\)"):
        dataset.split(goals, num_train=len(kept), num_eval=1)


def test_wrong_env_corrupt_and_missing_files_are_clear_errors(tmp_path) -> None:
    path = os.path.join(tmp_path, "goals.npz")
    _write(path, env="hopper")
    with pytest.raises(ValueError, match="for env 'hopper', not 'maze'"):
        dataset.load_goals(path, env="maze")
    with open(path, "r+b") as f:  # truncate the zip: a crash of some other writer
        f.truncate(os.path.getsize(path) // 2)
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        dataset.load_goals(path)
    with pytest.raises(FileNotFoundError):
        dataset.load_goals(os.path.join(tmp_path, "nope.npz"))
    other = os.path.join(tmp_path, "other.npz")
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a chronogem goal dataset"):
        dataset.load_goals(other)


def test_interrupted_write_leaves_no_dataset(tmp_path, monkeypatch) -> None:
    path = os.path.join(tmp_path, "goals.npz")

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        _write(path)
    assert os.listdir(tmp_path) == []


def test_every_config_field_is_documented() -> None:
    docs = field_docs(ExplorerConfig)
    from dataclasses import fields

    assert {f.name for f in fields(ExplorerConfig)} <= set(docs)


def test_explore_command_end_to_end(tmp_path, capsys, monkeypatch) -> None:
    out = os.path.join(tmp_path, "run")
    for variable in cpu_threads.USER_VARIABLES:
        monkeypatch.delenv(variable, raising=False)
    threads = torch.get_num_threads()
    try:
        rc = main(["explore", "--env", "maze", "--num-states", "64", "--branching", "2", "--horizon", "6",
                   "--density", "nsf", "--density-hparams", "hidden_features=16,num_layers=2", "--batch-size", "64",
                   "--out", out, "--no-compile-density",
                   "--no-progress", "--log-every", "3"])
        # torch on the CPU beside JAX on the CPU: half the CPUs (chronogem.cpu_threads)
        assert torch.get_num_threads() == max(1, cpu_threads.available_cpus() // 2)
    finally:
        torch.set_num_threads(threads)  # a process-wide setting: the other tests keep theirs
    assert rc == 0
    assert sorted(os.listdir(out)) == ["goals.npz", "heatmap.png", "log.jsonl", "run.json", "summary.json"]
    g = dataset.load_goals(os.path.join(out, "goals.npz"), env="maze", with_ancestry=True)
    assert g.obs.shape == (64, 2) and g.meta["interactions"] == 64 * 2 * 6
    assert g.meta["config"]["resampling"] == "systematic"  # the maze's CPU default
    lines = open(os.path.join(out, "log.jsonl")).read().splitlines()
    assert len(lines) == 6 and "entropy_estimate" in json.loads(lines[0])
    printed = capsys.readouterr().out
    assert "step     3" in printed and "fit" in printed and "CPU thread(s)" in printed


def test_explore_command_rejects_unknown_names(tmp_path, capsys) -> None:
    assert main(["explore", "--env", "pong", "--out", str(tmp_path)]) == 2
    assert "unknown env 'pong'" in capsys.readouterr().err
    assert main(["explore", "--density", "kde", "--out", str(tmp_path)]) == 2
    assert "unknown density model" in capsys.readouterr().err


def test_compilation_cache_folder_follows_the_user(tmp_path, monkeypatch) -> None:
    """The command-line tools' persistent JAX cache: an explicit folder wins, ``CHRONOGEM_JAX_CACHE=off``
    turns it off, a folder given to JAX directly is kept, and by default it lives under the user's cache."""
    import jax

    import chronogem

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv(chronogem.CACHE_VARIABLE, "off")
        assert chronogem.enable_compilation_cache() is None
        assert jax.config.jax_compilation_cache_dir == before
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax_own"))
        monkeypatch.delenv(chronogem.CACHE_VARIABLE)
        assert chronogem.enable_compilation_cache() == str(tmp_path / "jax_own")
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        assert chronogem.enable_compilation_cache() == str(tmp_path / "xdg" / "chronogem" / "jax")
        assert os.path.isdir(tmp_path / "xdg" / "chronogem" / "jax")
        assert chronogem.enable_compilation_cache(str(tmp_path / "mine")) == str(tmp_path / "mine")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mine")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
