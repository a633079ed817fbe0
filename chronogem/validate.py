"""Range checks that config dataclasses run on themselves when they are built (``__post_init__``).

Every failure is a ``ConfigError`` (a ``ValueError``) whose message names the class, the field, the value
and what is allowed, so that the command-line tools can print it as one line."""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable


class ConfigError(ValueError):
    """A config field outside its allowed range."""


class UnknownFieldError(ConfigError, TypeError):
    """A keyword that names no field of a config (an env override, a density hyperparameter). A TypeError
    too, like Python's own error for an unknown keyword argument."""


def unknown_fields(what: str, given: Iterable[str], valid: Iterable[str]) -> None:
    """Raise an UnknownFieldError naming every name in ``given`` that is not in ``valid``; ``what`` says
    whose fields they would be ("override(s) for env 'maze'")."""
    valid = set(valid)
    unknown = sorted(set(given) - valid)
    if unknown:
        raise UnknownFieldError(f"unknown {what}: {unknown}; valid: {sorted(valid)}")


def require(config: Any, name: str, ok: Callable[[Any], bool], allowed: str) -> None:
    """Raise a ConfigError unless ``ok(config.name)``; a value of the wrong type fails too."""
    value = getattr(config, name)
    try:
        good = bool(ok(value))
    except (TypeError, ValueError):
        good = False
    if not good:
        raise ConfigError(f"{type(config).__name__}.{name} = {value!r}: must be {allowed}")


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def positive(config: Any, *names: str) -> None:
    """Each field a finite number > 0."""
    for name in names:
        require(config, name, lambda v: _number(v) and v > 0, "a finite number > 0")


def at_least(config: Any, minimum: float, *names: str) -> None:
    """Each field a finite number >= ``minimum``."""
    for name in names:
        require(config, name, lambda v: _number(v) and v >= minimum, f"a finite number >= {minimum:g}")


def integer_at_least(config: Any, minimum: int, *names: str) -> None:
    """Each field an integer >= ``minimum``."""
    for name in names:
        require(config, name, lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum,
                f"an integer >= {minimum}")


def finite(config: Any, *names: str) -> None:
    """Each field a finite number."""
    for name in names:
        require(config, name, _number, "a finite number")


def in_interval(config: Any, name: str, low: float, high: float, closed_low: bool = True,
                closed_high: bool = True) -> None:
    """The field a finite number in the interval (brackets as given)."""
    def ok(v: Any) -> bool:
        return _number(v) and (v >= low if closed_low else v > low) and (v <= high if closed_high else v < high)

    interval = f"{'[' if closed_low else '('}{low:g}, {high:g}{']' if closed_high else ')'}"
    require(config, name, ok, f"in {interval}")


def one_of(config: Any, name: str, choices: Iterable[Any]) -> None:
    """The field one of ``choices``."""
    choices = tuple(choices)
    require(config, name, lambda v: v in choices, "one of " + ", ".join(repr(c) for c in choices))


def boolean(config: Any, *names: str) -> None:
    """Each field True or False."""
    for name in names:
        require(config, name, lambda v: isinstance(v, bool), "true or false")


def instance(config: Any, name: str, cls: type) -> None:
    """The field an instance of ``cls`` (a nested config)."""
    require(config, name, lambda v: isinstance(v, cls), f"a {cls.__name__}")


def widths(config: Any, name: str) -> None:
    """The field a non-empty tuple of integers >= 1 (hidden-layer widths)."""
    require(config, name, lambda v: isinstance(v, tuple) and len(v) > 0
            and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in v),
            "a non-empty tuple of integers >= 1")
