"""Name -> environment constructor, with overrides checked against each env's config fields."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from chronogem import validate
from chronogem.envs.core import Env
from chronogem.envs.maze import Maze, MazeConfig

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

Extent = tuple[float, float, float, float]


@dataclasses.dataclass(frozen=True)
class Traits:
    """What the tools do differently per env (reports, pictures, rendering), asked of this table by the env's
    name instead of branched on it."""

    rooms: bool
    """The env has walls and named rooms (``walls``, ``free_cell_mask``, ``room_index``, ``config.rooms``):
    reports give free-space coverage and room shares, and pictures draw the walls."""

    body: bool
    """A MuJoCo body: it can be rendered (videos, frames) and imitates demonstrations as videos."""

    planar: bool
    """The root moves along x only (a 2-D body): reports add the x histogram."""

    grid: tuple[Extent, float]
    """The fixed grid of coverage: (extent (x0, x1, y0, y1), cell). The maze is its square; the bodies a square
    around the origin wide enough for what ChronoGEM reached on the GPU (points outside are counted as
    outside, never dropped silently)."""


_BODY = dict(rooms=False, body=True)
TRAITS: dict[str, Traits] = {
    "maze": Traits(rooms=True, body=False, planar=False, grid=((-100.0, 100.0, -100.0, 100.0), 2.0)),
    "hopper": Traits(**_BODY, planar=True, grid=((-20.0, 20.0, -20.0, 20.0), 0.25)),
    "walker2d": Traits(**_BODY, planar=True, grid=((-20.0, 20.0, -20.0, 20.0), 0.25)),
    "halfcheetah": Traits(**_BODY, planar=True, grid=((-40.0, 40.0, -40.0, 40.0), 0.5)),
    "ant": Traits(**_BODY, planar=False, grid=((-40.0, 40.0, -40.0, 40.0), 0.5)),
    "humanoid": Traits(**_BODY, planar=False, grid=((-20.0, 20.0, -20.0, 20.0), 0.25)),
}
BODY_NAMES: tuple[str, ...] = tuple(n for n in NAMES if TRAITS[n].body)


def traits(name: str) -> Traits:
    """``TRAITS[name]``; an unknown name is a ValueError naming the valid ones."""
    _check_name(name)
    return TRAITS[name]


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
    if not TRAITS[name].body:
        _maze_config(**overrides)
        return Maze.obs_dim
    from chronogem.envs.locomotion import asset_obs_dim

    return asset_obs_dim(_body_config(name, **overrides).asset)
