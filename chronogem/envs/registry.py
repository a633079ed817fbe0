"""Name -> environment constructor, with overrides checked against each env's config fields."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from chronogem.envs.core import Env
from chronogem.envs.maze import Maze, MazeConfig

_BODY_NAMES = ("hopper", "walker2d", "halfcheetah", "ant", "humanoid")
NAMES: tuple[str, ...] = ("maze",) + _BODY_NAMES


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _make_maze(**overrides: Any) -> Env:

    _check_overrides("maze", overrides, _field_names(MazeConfig))
    return Maze(MazeConfig(**overrides))


def _make_body(name: str, **overrides: Any) -> Env:
    # Imported here so that `make("maze")` never pays for loading MuJoCo.
    from chronogem.envs.locomotion import BODIES, Locomotion, PhysicsOptions

    config = BODIES[name]
    body_fields = _field_names(type(config))
    physics_fields = _field_names(PhysicsOptions)
    _check_overrides(name, overrides, body_fields | physics_fields)
    physics = {k: overrides.pop(k) for k in list(overrides) if k in physics_fields}
    config = dataclasses.replace(config, **overrides)
    config = dataclasses.replace(config, physics=dataclasses.replace(config.physics, **physics))
    return Locomotion(name, config)


def _check_overrides(name: str, overrides: dict[str, Any], valid: set[str]) -> None:
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise TypeError(f"unknown override(s) {unknown} for env {name!r}; valid: {sorted(valid)}")


_CONSTRUCTORS: dict[str, Callable[..., Env]] = {"maze": _make_maze}
for _name in _BODY_NAMES:
    _CONSTRUCTORS[_name] = lambda _n=_name, **kw: _make_body(_n, **kw)


def make(name: str, **overrides: Any) -> Env:
    """Build the registered env ``name`` ("maze", "hopper", "walker2d", "halfcheetah", "ant",
    "humanoid"); ``overrides`` replace fields of its config (``MazeConfig``, or ``BodyConfig`` and
    ``PhysicsOptions`` for the bodies)."""
    if name not in _CONSTRUCTORS:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(NAMES)}")
    return _CONSTRUCTORS[name](**overrides)
