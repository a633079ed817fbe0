"""Files and fixtures that the imitation and rendering tests share: hopper, the OpenGL backend (None where
none works), a C3PO command-line parser, and a hand-made policy folder."""

from __future__ import annotations

import argparse
import os

import pytest
import torch

from c3po import render
from chronogem import envs
from chronogem.agents import Actor, RunningNorm


@pytest.fixture(scope="module")
def hopper() -> envs.Env:
    return envs.make("hopper")


@pytest.fixture(scope="module")
def backend() -> str | None:
    try:
        return render.gl_backend()
    except RuntimeError:
        return None


def parser() -> argparse.ArgumentParser:
    from c3po.cli import build_parser

    return build_parser()


def write_policy(path: os.PathLike, env: envs.Env) -> None:
    from c3po.policy import POLICY_FORMAT

    actor = Actor(2 * env.obs_dim, env.action_dim, (16,), torch.as_tensor(env.action_low),
                  torch.as_tensor(env.action_high))
    os.makedirs(path, exist_ok=True)
    torch.save({"format": POLICY_FORMAT, "env": env.name, "env_overrides": {}, "obs_dim": env.obs_dim,
                "action_dim": env.action_dim, "hidden": (16,), "normalize_obs": True, "obs_clip": 10.0,
                "action_low": torch.as_tensor(env.action_low), "action_high": torch.as_tensor(env.action_high),
                "actor": actor.state_dict(), "obs_norm": RunningNorm(2 * env.obs_dim).state_dict(), "eps": 0.5,
                "env_steps": 0}, os.path.join(path, "policy.pt"))
