"""Numbers as the reports print them: mean ± deviation, and markdown tables."""

from __future__ import annotations

import math
import os
import platform
from typing import Any

import jax


def pm(mean: float, std: float, digits: int = 3) -> str:
    """"mean ± std" with ``digits`` significant digits of the mean, "n/a" for a missing (NaN) mean."""
    return "n/a" if not math.isfinite(mean) else f"{mean:.{digits}g} ± {std:.2g}"


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A markdown table; floats with 3 significant digits."""
    def fmt(v: Any) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def device_name() -> str:
    """The accelerator JAX simulates on, or the CPU, in words (results are recorded with it)."""
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    return f"{dev.device_kind} ({dev.platform})"
