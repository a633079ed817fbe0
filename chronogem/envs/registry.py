"""Name -> environment constructor, with overrides checked against each env's config fields."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from chronogem import validate
from chronogem.envs.core import Env
from chronogem.envs.maze import Maze, MazeConfig
from chronogem.envs.spec import SPECS

_BODY_NAMES = ("hopper", "walker2d", "halfcheetah", "ant", "humanoid")

ENGINE_FIELDS = frozenset({"engine", "engine_threads"})
"""Overrides that choose how a body's model is stepped (``BodyConfig.engine``, ``engine_threads``), not what
it is: a goal set, run, policy or expert records its env's overrides without them (``identity_overrides``),
so that what one engine made is used on the other."""


def identity_overrides(overrides: dict[str, Any] | None) -> dict[str, Any]:
    """``overrides`` without ``ENGINE_FIELDS``: the env's identity, as records keep and compare it."""
    return {k: v for k, v in dict(overrides or {}).items() if k not in ENGINE_FIELDS}


def engine_overrides(overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The ``ENGINE_FIELDS`` of ``overrides`` alone: how to step, to add to a record's identity."""
    return {k: v for k, v in dict(overrides or {}).items() if k in ENGINE_FIELDS}
NAMES: tuple[str, ...] = ("maze",) + _BODY_NAMES

BODY_NAMES: tuple[str, ...] = tuple(n for n in NAMES if SPECS[n].body)


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _maze_config(**overrides: Any) -> MazeConfig:
    validate.unknown_fields("override(s) for env 'maze'", overrides, _field_names(MazeConfig))
    return MazeConfig(**overrides)


def _body_config(name: str, **overrides: Any) -> Any:
    # Imported here so that `make("maze")` never pays for loading MuJoCo.
    from chronogem.envs.locomotion import BODIES, PhysicsOptions

    config = BODIES[name]
    physics_fields = _field_names(PhysicsOptions)
    validate.unknown_fields(f"override(s) for env {name!r}", overrides, _field_names(type(config)) | physics_fields)
    physics = {k: overrides.pop(k) for k in list(overrides) if k in physics_fields}
    config = dataclasses.replace(config, **overrides)  # each replace runs the config's own checks
    return dataclasses.replace(config, physics=dataclasses.replace(config.physics, **physics))


def _make_maze(**overrides: Any) -> Env:
    return Maze(_maze_config(**overrides))


def _make_body(name: str, **overrides: Any) -> Env:
    from chronogem.envs.locomotion import Locomotion

    return Locomotion(name, _body_config(name, **overrides))


_CONSTRUCTORS: dict[str, Callable[..., Env]] = {"maze": _make_maze}
for _name in _BODY_NAMES:
    _CONSTRUCTORS[_name] = lambda _n=_name, **kw: _make_body(_n, **kw)


def _check_name(name: str) -> None:
    if name not in _CONSTRUCTORS:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(NAMES)}")


def make(name: str, **overrides: Any) -> Env:
    """Build the registered env ``name`` ("maze", "hopper", "walker2d", "halfcheetah", "ant",
    "humanoid"); ``overrides`` replace fields of its config (``MazeConfig``, or ``BodyConfig`` and
    ``PhysicsOptions`` for the bodies). An unknown name or override, or an override outside its field's
    range, is a ValueError of one line (``chronogem.validate.ConfigError``)."""
    _check_name(name)
    return _CONSTRUCTORS[name](**overrides)


def obs_dim(name: str, **overrides: Any) -> int:
    """The observation width of ``make(name, **overrides)`` without building it (no MJX model): the maze
    2, a body 3 per body of its MuJoCo model but the world. Overrides are checked as ``make`` checks them."""
    _check_name(name)
    if not SPECS[name].body:
        _maze_config(**overrides)
        return Maze.obs_dim
    from chronogem.envs.locomotion import asset_obs_dim

    return asset_obs_dim(_body_config(name, **overrides).asset)
