"""``mujoco.mjx`` without the lines MJX prints when NVIDIA Warp is missing.

mujoco-mjx tries to import Warp (an optional GPU backend, the ``mujoco-mjx[warp]`` extra) when
``mujoco.mjx`` is imported and, without it, prints "Failed to import warp: No module named 'warp'" and
"Failed to import mujoco_warp: ..." on stdout (``mujoco/mjx/warp/__init__.py``, in 4.1.0 and in 3.17.0
alike, so no bounds that admit the versions the suite runs with avoid it). They are plain prints, with no
logger or environment variable to turn them off, and this library never uses the Warp backend (MJX runs on
JAX here), so the import runs with stdout captured and every other line it prints is passed on.
"""

from __future__ import annotations

import contextlib
import io
import sys
from types import ModuleType

_WARP_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx() -> ModuleType:
    """``mujoco.mjx``, imported with its Warp messages dropped (once: later imports are cached)."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        from mujoco import mjx
    for line in printed.getvalue().splitlines(keepends=True):
        if not line.startswith(_WARP_NOISE):
            sys.stdout.write(line)
    return mjx
