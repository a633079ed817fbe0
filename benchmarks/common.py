"""Helpers shared by the benchmark scripts: device description, timing, and result files."""

from __future__ import annotations

import time
from typing import Any, Callable


def device_name() -> str:
    """A human-readable name of the accelerator JAX runs on (or the CPU)."""
    from chronogem.report import device_name as name

    return name()


def timed(fn: Callable[[], Any], sync: Callable[[Any], Any]) -> tuple[Any, float]:
    """Run ``fn`` once and wait for its result with ``sync``; returns (result, seconds)."""
    t0 = time.perf_counter()
    out = fn()
    sync(out)
    return out, time.perf_counter() - t0


def write_atomic(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename, so a crash leaves no half file."""
    from chronogem.files import write_text

    write_text(path, text)


def write_json(path: str, payload: dict) -> None:
    from chronogem.files import write_json as write

    write(path, payload, sort_keys=True)


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"

