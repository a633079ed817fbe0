"""Files that are never half written: every result, dataset, checkpoint and picture goes through a
temporary file in the target's folder and a rename, so a crash or an interrupt leaves either the old file
or the new one. Also the one way saved torch files are read back: a damaged or foreign file is a clear
error, not a stack trace from inside torch.load."""

from __future__ import annotations

import json
import os
import tempfile
from typing import IO, Any, Callable

import torch


def atomic_write(path: str, write: Callable[[str], None], suffix: str = "") -> str:
    """``write(tmp)`` to a temporary file in ``path``'s folder, then rename it to ``path``. The file gets the
    usual permissions (the umask's), not the temporary file's private ones; ``suffix`` is for writers that
    pick the format from the name. Returns ``path``."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix="." + os.path.basename(path) + "-", suffix=suffix or ".tmp")
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def atomic_file(path: str, write: Callable[[IO], None], mode: str = "w") -> str:
    """``write(f)`` on an open temporary file (``mode`` "w" or "wb"), then rename it to ``path``."""

    def to_path(tmp: str) -> None:
        with open(tmp, mode) as f:
            write(f)

    return atomic_write(path, to_path)


def write_text(path: str, text: str) -> str:
    return atomic_file(path, lambda f: f.write(text))


def write_json(path: str, payload: Any, **dumps: Any) -> str:
    """``payload`` as JSON (``dumps``: json.dumps options; indent 2 unless given), atomically."""
    dumps.setdefault("indent", 2)
    return write_text(path, json.dumps(payload, **dumps) + "\n")


def load_torch(file: str, fmt: str, what: str) -> dict:
    """A dict saved with torch.save whose "format" entry is ``fmt``; ``what`` names it in errors (missing,
    damaged, or some other file)."""
    if not os.path.exists(file):
        raise FileNotFoundError(f"no {what} at {file}")
    try:
        saved = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:  # a damaged file raises one of many error types inside torch.load
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""  # torch adds paragraphs of advice
        raise ValueError(f"{file}: corrupt or unreadable {what} ({type(err).__name__}: {first})") from err
    if not isinstance(saved, dict) or saved.get("format") != fmt:
        raise ValueError(f"{file}: not a {what} file (expected format {fmt!r})")
    return saved


def tuplify(x: Any) -> Any:
    """JSON lists back to the tuples that configs (env overrides, layouts) are written with, recursively."""
    if isinstance(x, list):
        return tuple(tuplify(v) for v in x)
    if isinstance(x, dict):
        return {k: tuplify(v) for k, v in x.items()}
    return x
