"""The bad-input tests' shared files: goal sets, policies and damaged files made once per module (``files``),
and a torch device that does not exist here."""

from __future__ import annotations

import json
import os
import pickle
from typing import Any

import numpy as np
import pytest
import torch

from chronogem import dataset, envs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# A torch device that does not exist here: no CUDA at all on a CPU build, else one past the last GPU.
NO_DEVICE = "cuda" if not torch.cuda.is_available() else f"cuda:{torch.cuda.device_count()}"


# -- the files the cases read ------------------------------------------------------------------------------
def _maze_obs(n: int, seed: int = 0) -> np.ndarray:
    """(n, 2) points around the default maze's start (50, 0), all in free space."""
    return (np.asarray([50.0, 0.0]) + np.random.default_rng(seed).uniform(-5, 5, (n, 2))).astype(np.float32)


def _goals(path: str, obs: np.ndarray, env: str = "maze", physics: dict | None = None, **kw: Any) -> str:
    dataset.save_goals(path, env=env, obs=obs, physics={"pos": obs} if physics is None else physics,
                       method="test", config={}, seed=0, interactions=0, **kw)
    return path


def _raw_npz(path: str, env: str = "maze", **arrays: Any) -> str:
    """An .npz with a goal dataset's meta but arrays that ``save_goals`` would never write."""
    meta = json.dumps({"format": dataset.FORMAT, "env": env, "env_overrides": {}})
    np.savez(path, meta=np.asarray(meta), **arrays)
    return path


def _policy(folder: str, env: str) -> str:
    """A C3PO policy folder (policy.pt of an untrained actor) for ``env``, written without training."""
    from c3po.policy import POLICY_FILE, POLICY_KIND
    from chronogem.agents import Actor, PolicyNet, RunningNorm, policy_file

    if env == "maze":
        obs_dim, low, high = 2, -torch.ones(2), torch.ones(2)
    else:
        from chronogem.envs.locomotion import BODIES, build_model

        model = build_model(BODIES[env])
        obs_dim = envs.obs_dim(env)
        low, high = (torch.as_tensor(model.actuator_ctrlrange[:, i], dtype=torch.float32) for i in (0, 1))
    actor = Actor(2 * obs_dim, low.numel(), (16,), low, high)
    meta = {"kind": POLICY_KIND, "env": env, "env_overrides": {}, "obs_dim": obs_dim, "velocity_dim": 0, "eps": 1.0,
            "env_steps": 0}
    os.makedirs(folder, exist_ok=True)
    torch.save(policy_file(PolicyNet(actor, RunningNorm(2 * obs_dim), True, meta)), os.path.join(folder, POLICY_FILE))
    return folder


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    d = str(tmp_path_factory.mktemp("bad_input"))
    p = lambda name: os.path.join(d, name)  # noqa: E731
    obs = _maze_obs(64)
    nan = obs.copy()
    nan[:] = np.nan
    inf_physics = obs.copy()
    inf_physics[3, 0] = np.inf
    np.save(p("array.npy"), obs)
    os.replace(p("array.npy"), p("renamed.npz"))
    with open(p("pickle.npz"), "wb") as f:
        pickle.dump({"obs": obs}, f)
    with open(p("not_a_policy.pt"), "wb") as f:
        f.write(b"not a torch file")
    return {
        "dir": d,
        "goals": _goals(p("goals.npz"), obs),
        "nan": _goals(p("nan.npz"), nan),
        "wide": _goals(p("wide.npz"), np.zeros((64, 3), np.float32)),
        "one_d": _raw_npz(p("one_d.npz"), obs=obs[:, 0]),
        "renamed_npy": p("renamed.npz"),
        "pickled_objects": _raw_npz(p("objects.npz"), obs=np.array([{"x": 1}] * 4, dtype=object)),
        "pickle": p("pickle.npz"),
        "inf_physics": _goals(p("inf_physics.npz"), obs, physics={"pos": inf_physics}),
        "hopper_goals": _goals(p("hopper.npz"), np.zeros((64, 12), np.float32), env="hopper",
                               physics={"qpos": np.zeros((64, 6))}),
        "hopper_narrow": _raw_npz(p("hopper_narrow.npz"), env="hopper", obs=np.zeros((64, 2), np.float32)),
        "no_ancestry": _goals(p("no_ancestry.npz"), np.zeros((64, 12), np.float32), env="hopper",
                              physics={"qpos": np.zeros((64, 6))}),
        "missing": p("missing.npz"),
        "maze_policy": _policy(p("maze_policy"), "maze"),
        "hopper_policy": _policy(p("hopper_policy"), "hopper"),
        "not_a_policy": p("not_a_policy.pt"),
        "out": p("out"),
    }


# -- the command lines -------------------------------------------------------------------------------------
# (tool, argv with {file} placeholders, words the error line must hold). Every case is refused before work.
