"""Config dataclasses as command-line options: one option per field, its help the docstring under the field.

Both command lines (``chronogem`` and ``c3po``) build their options here, so a field's type decides its
parser in one place: numbers and strings as themselves, booleans as --name / --no-name, tuples as
comma-separated values, (name, value) pairs as NAME=VALUE,..., a Literal as a choice, and an optional
number or string also takes "none" (the field set to None). Every option defaults to "not given", so that the caller
can layer the config's defaults, per-env defaults and a checkpoint's saved values under what was typed.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import textwrap
import typing
from typing import Any, Callable

NONE = "none"  # an optional number given as "none": the field is set to None


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass (the string literal after the annotation)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _top_level_items(text: str) -> list[str]:
    """``text`` split at the commas outside brackets: 'a=1,start=[5,6]' -> ['a=1', 'start=[5,6]']."""
    items, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "[(":
            depth += 1
        elif ch in "])":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    return items + [text[start:]]


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def parse_pairs(text: str, option: str | None = None) -> tuple[tuple[str, Any], ...]:
    """'hidden_features=64,num_layers=4' -> (("hidden_features", 64), ("num_layers", 4)); values are read
    as JSON where they parse (numbers, true/false, null, and lists, which become tuples: 'start=[500,500]'),
    else kept as strings. ``option`` names the option in the error (argparse names the ones it parses
    itself)."""
    out = []
    for item in filter(None, (s.strip() for s in _top_level_items(text))):
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"{option + ': ' if option else ''}expected name=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            val: Any = _tuples(json.loads(v))
        except json.JSONDecodeError:
            if v.strip()[:1] and v.strip()[0] in "[(":
                raise argparse.ArgumentTypeError(f"{option + ': ' if option else ''}{k.strip()}: a list must be "
                                                 f"JSON, as [500, 500], got {v!r}") from None
            val = v
        out.append((k.strip(), val))
    return tuple(out)


def _tuple_of(kind: Callable[[str], Any]) -> Callable[[str], tuple]:
    def parse(text: str) -> tuple:
        try:
            return tuple(kind(v) for v in text.replace(" ", "").split(",") if v)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected comma-separated values, got {text!r}") from err
    return parse


def _optional(kind: Callable[[str], Any]) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        return NONE if text.strip().lower() == NONE else kind(text)
    return parse


_PARSERS: dict[str, Callable[[str], Any]] = {
    "int": int, "float": float, "str": str, "float | None": _optional(float), "int | None": _optional(int),
    "str | None": _optional(str), "tuple[int, ...]": _tuple_of(int), "tuple[float, ...]": _tuple_of(float),
    "tuple[str, ...]": _tuple_of(str),
    "tuple[tuple[str, object], ...]": parse_pairs,
}


def _shown(value: Any) -> str:
    if isinstance(value, tuple) and all(isinstance(v, tuple) and len(v) == 2 for v in value):
        return ",".join(f"{k}={v}" for k, v in value) or "none"
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return str(value)


def add_config_options(parser: argparse.ArgumentParser, cls: type, defaults: dict[str, Any] | None = None,
                       aliases: dict[str, list[str]] | None = None, skip: tuple[str, ...] = (),
                       alternative: tuple[str, dict[str, Any]] | None = None) -> None:
    """One option per field of the dataclass ``cls`` (but ``skip``), default None (= not given), help from
    its docstring ending with the default shown once: ``defaults`` (e.g. an env's) where given, else the
    field's. ``aliases``: more option names of a field. ``alternative`` (when, defaults): other defaults
    that apply in some case, shown beside the default of each field they change (e.g. ("on a CPU", ...))."""
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = (defaults or {}).get(f.name, f.default)
        shown = f"default: {_shown(default)}"
        if alternative is not None and f.name in alternative[1]:
            shown += f"; {alternative[0]}: {_shown(alternative[1][f.name])}"
        help_text = (docs.get(f.name, "") + f" ({shown})").replace("%", "%%")
        names = ["--" + f.name.replace("_", "-")] + list((aliases or {}).get(f.name, []))
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        choices = typing.get_args(hints[f.name]) if typing.get_origin(hints[f.name]) is typing.Literal else None
        if kind in ("bool", "bool | None"):  # --name / --no-name; not given: the config's own (None or a bool)
            parser.add_argument(*names, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                                help=help_text)
        elif choices:
            parser.add_argument(*names, dest=f.name, choices=choices, default=None, help=help_text)
        elif kind in _PARSERS:
            parser.add_argument(*names, dest=f.name, type=_PARSERS[kind], default=None, help=help_text)
        else:  # a new field type must get a parser here, not be skipped silently
            raise TypeError(f"no command-line parser for {cls.__name__}.{f.name}: {f.type}")


def given_fields(args: argparse.Namespace, cls: type, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """The fields of ``cls`` given on the command line ("none" read as None), but ``skip`` (those the
    command builds options of its own for, as ``add_config_options``' skip)."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        value = getattr(args, f.name, None)
        if value is not None:
            optional = "None" in (f.type if isinstance(f.type, str) else str(f.type))
            out[f.name] = None if optional and value == NONE else value
    return out
