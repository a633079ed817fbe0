"""Numbers as the reports print them: mean ± deviation, and markdown tables."""

from __future__ import annotations

import math
import os
import platform
import subprocess
import time
from typing import Any

import jax

from chronogem.files import file_record


def pm(mean: float, std: float, digits: int = 3) -> str:
    """"mean ± std" with ``digits`` significant digits of the mean, "n/a" for a missing (NaN) mean."""
    return "n/a" if not math.isfinite(mean) else f"{mean:.{digits}g} ± {std:.2g}"


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A markdown table; floats with 3 significant digits, an empty cell as "| |"."""
    def fmt(v: Any) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    def line(cells: list[Any]) -> str:
        return "|" + "|".join(f" {c} " if c != "" else " " for c in map(fmt, cells)) + "|"

    return "\n".join([line(header), "|" + "---|" * len(header)] + [line(r) for r in rows]) + "\n"


def code_commit() -> dict[str, Any]:
    """The git commit of the code that runs (``commit``, None outside a git checkout) and whether the checkout
    differs from it (``modified``)."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "modified": None}
    if commit.returncode:
        return {"commit": None, "modified": None}
    return {"commit": commit.stdout.strip(), "modified": bool(status.stdout.strip())}


def provenance(inputs: dict[str, str] | None = None) -> dict[str, Any]:
    """What a run records of where it comes from: its input files (name -> path, each with its content's
    hash: ``files.file_record``), the code's commit, the device and the date."""
    return {"inputs": {name: file_record(path) for name, path in (inputs or {}).items()},
            "code": code_commit(), "device": device_name(), "date": time.strftime("%Y-%m-%d")}


def device_name() -> str:
    """The accelerator JAX simulates on, or the CPU, in words (results are recorded with it)."""
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    return f"{dev.device_kind} ({dev.platform})"
