"""Shared fixtures: one env object and one compiled reset/step per env name for the whole session, and
JAX's persistent compilation cache in pytest's own cache folder, because MJX compiles for tens of
seconds per model on a small CPU."""

from __future__ import annotations

import dataclasses
import os
from typing import Callable

import jax
import pytest
import torch

import chronogem  # noqa: F401  (sets JAX's memory behaviour before any JAX computation)
from chronogem import cpu_threads, envs

NUM = 4  # batch size of the env contract tests: small, but more than one so batching is exercised


def pytest_configure(config: pytest.Config) -> None:
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers and not any(os.environ.get(v) for v in cpu_threads.USER_VARIABLES):
        # one thread per core in every worker oversubscribes the CPU: chronogem/cpu_threads.py says what that costs
        torch.set_num_threads(cpu_threads.threads_per_process(cpu_threads.available_cpus(), int(workers)))
    cache = getattr(config, "cache", None)  # absent under -p no:cacheprovider: then no compilation cache
    cache_dir = cache.mkdir("jax-compilation-cache") if cache else None
    if cache_dir is not None:
        # the command-line tools that tests run in this process turn the cache on there too (CACHE_VARIABLE)
        os.environ[chronogem.CACHE_VARIABLE] = str(cache_dir)
        chronogem.enable_compilation_cache(str(cache_dir))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@dataclasses.dataclass
class CompiledEnv:
    env: envs.Env
    reset: Callable  # key -> State with NUM states
    step: Callable  # (State, action) -> State


_COMPILED: dict[tuple, CompiledEnv] = {}


def compiled_env(name: str, **overrides) -> CompiledEnv:
    """The session's env ``name`` (built with ``overrides``, e.g. ``engine="mjx"``; the default engine on
    this CPU is MuJoCo C) with its jitted reset (batch NUM) and step."""
    key = (name, tuple(sorted(overrides.items())))
    if key not in _COMPILED:
        env = envs.make(name, **overrides)
        _COMPILED[key] = CompiledEnv(
            env=env, reset=jax.jit(lambda key, e=env: e.reset(key, NUM)), step=jax.jit(env.step)
        )
    return _COMPILED[key]


@pytest.fixture(params=envs.NAMES)
def any_env(request: pytest.FixtureRequest) -> CompiledEnv:
    return compiled_env(request.param)


@pytest.fixture(params=list(envs.BODY_NAMES))
def body(request: pytest.FixtureRequest) -> CompiledEnv:
    return compiled_env(request.param)


@pytest.fixture
def one_torch_thread():
    """Torch on one intra-op thread for the test (modules opt in with ``pytestmark``): their networks are
    tiny and this CPU is small and shared, and with two threads a (256, 64) matmul was measured 100x
    slower than with one (thread synchronisation dominates)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def spy_updates(monkeypatch):
    """Every update runner the training loop builds (``chronogem.agents.loop.make_updates``), in a list, to
    check that a loop ran the mode it should."""
    from chronogem.agents import loop

    made: list = []
    real = loop.make_updates

    def spy(*args, **kwargs):
        made.append(real(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(loop, "make_updates", spy)
    return made


def assert_drawn(path: str, min_colours: int = 4) -> None:
    """The PNG at ``path`` decodes and holds a picture: a size, and at least ``min_colours`` colours (an empty
    or one-colour canvas fails, as a figure whose drawing failed would)."""
    from PIL import Image

    with Image.open(path) as im:
        im.load()
        assert im.format == "PNG" and im.width > 10 and im.height > 10, path
        colours = im.convert("RGB").getcolors(maxcolors=1 << 24)
        assert len(colours) >= min_colours, f"{path}: {len(colours)} colour(s)"
