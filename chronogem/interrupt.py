"""Ctrl-C as a flag that a loop checks between its steps, so that what it saves on the way out is of a
consistent state."""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any, Callable, Iterator


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[Callable[[], bool]]:
    """Turn the first Ctrl-C (or SIGTERM: what torchrun and batch schedulers send) into a flag the loop
    checks between steps (so the checkpoint it then writes is of a consistent state); a second one raises
    KeyboardInterrupt at once. Outside the main thread signals cannot be caught, and the flag stays false."""
    flag = [False]
    if threading.current_thread() is not threading.main_thread():
        yield lambda: flag[0]
        return

    def handler(signum: int, frame: Any) -> None:
        if flag[0]:
            raise KeyboardInterrupt
        flag[0] = True

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: flag[0]
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
