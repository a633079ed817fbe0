"""Numbers as the reports print them: mean ± deviation, and markdown tables."""

from __future__ import annotations

import math
from typing import Any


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
