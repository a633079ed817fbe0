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
    from c3po.policy import POLICY_KIND
    from chronogem.agents import PolicyNet, policy_file

    actor = Actor(2 * env.obs_dim, env.action_dim, (16,), torch.as_tensor(env.action_low),
                  torch.as_tensor(env.action_high))
    meta = {"kind": POLICY_KIND, "env": env.name, "env_overrides": {}, "obs_dim": env.obs_dim, "velocity_dim": 0,
            "eps": 0.5, "env_steps": 0}
    os.makedirs(path, exist_ok=True)
    torch.save(policy_file(PolicyNet(actor, RunningNorm(2 * env.obs_dim), True, meta)), os.path.join(path, "policy.pt"))
