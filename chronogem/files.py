"""Files that are never half written: every result, dataset, checkpoint and picture goes through a
temporary file in the target's folder and a rename, so a crash or an interrupt leaves either the old file
or the new one. Also the one way saved torch files are read back: a damaged or foreign file is a clear
error, not a stack trace from inside torch.load."""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import os
import re
import shutil
import tempfile
from typing import IO, Any, Callable, Iterator

import numpy as np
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


def save_png(path: str, picture: Any, dpi: int = 120) -> str:
    """A PNG of ``picture``, atomically: an (H, W, 3) uint8 image array, or a matplotlib figure (at ``dpi``).
    The temporary name is ``atomic_write``'s, which ``remove_stale_temporaries`` knows."""
    if isinstance(picture, np.ndarray):
        from PIL import Image

        return atomic_write(path, lambda tmp: Image.fromarray(picture).save(tmp, format="PNG"), ".png")
    return atomic_write(path, lambda tmp: picture.savefig(tmp, dpi=dpi, format="png"), ".png")


def write_json(path: str, payload: Any, **dumps: Any) -> str:
    """``payload`` as JSON (``dumps``: json.dumps options; indent 2 unless given), atomically."""
    dumps.setdefault("indent", 2)
    return write_text(path, json.dumps(payload, **dumps) + "\n")


def load_torch(file: str, fmt: str | tuple[str, ...], what: str) -> dict:
    """A dict saved with torch.save whose "format" entry is ``fmt`` (or one of them); ``what`` names it in
    errors (missing, damaged, or some other file)."""
    formats = (fmt,) if isinstance(fmt, str) else tuple(fmt)
    if not os.path.exists(file):
        raise FileNotFoundError(f"no {what} at {file}")
    try:
        saved = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:  # a damaged file raises one of many error types inside torch.load
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""  # torch adds paragraphs of advice
        raise ValueError(f"{file}: corrupt or unreadable {what} ({type(err).__name__}: {first})") from err
    if not isinstance(saved, dict) or saved.get("format") not in formats:
        raise ValueError(f"{file}: not a {what} file (expected format {formats[0]!r})")
    return saved


def file_record(path: str) -> dict[str, Any]:
    """An input as a run records it: the path as given and the sha256 of its content (of a run folder: of
    the file that is read from it, named in ``file``). A missing path is recorded as such."""
    record: dict[str, Any] = {"path": path}
    target = path
    if os.path.isdir(path):  # a C3PO run folder or an expert folder: the file read from it
        found = [f for f in ("policy.pt", "expert.pt") if os.path.isfile(os.path.join(path, f))]
        if not found:
            return {**record, "sha256": None}
        target = os.path.join(path, found[0])
        record["file"] = found[0]
    if not os.path.isfile(target):
        return {**record, "sha256": None}
    digest = hashlib.sha256()
    with open(target, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return {**record, "sha256": digest.hexdigest()}


def tuplify(x: Any) -> Any:
    """JSON lists back to the tuples that configs (env overrides, layouts) are written with, recursively."""
    if isinstance(x, list):
        return tuple(tuplify(v) for v in x)
    if isinstance(x, dict):
        return {k: tuplify(v) for k, v in x.items()}
    return x


# -- run folders --------------------------------------------------------------------------------------------
def check_output_folder(out: str, option: str = "--out") -> None:
    """That a run's output folder ``out`` can be made and written: ``out`` is a folder or does not exist yet,
    and its nearest existing ancestor is a folder this process may write in. A ValueError naming ``option``
    otherwise, so a command refuses a bad folder before any work rather than failing at its first write."""
    path = os.path.abspath(out)
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{option} {out}: a file, not a folder")
    probe = path
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise ValueError(f"{option} {out}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {out}: cannot write in {probe}")


# atomic_write's temporary names: "." + the target's name + "-" + mkstemp's 8 random characters + a suffix
_TEMPORARY = re.compile(r"^\..+-[A-Za-z0-9_]{8}\.[A-Za-z0-9]+$")


def remove_stale_temporaries(folder: str) -> list[str]:
    """Remove the temporary files that ``atomic_write`` leaves in ``folder`` when the process is killed
    mid-write (``.NAME-XXXXXXXX.tmp``, or another suffix); returns their names. Call it only where no other process writes into
    the same folder (one run per folder)."""
    if not os.path.isdir(folder):
        return []
    stale = [f for f in os.listdir(folder) if _TEMPORARY.match(f) and os.path.isfile(os.path.join(folder, f))]
    for f in stale:
        os.remove(os.path.join(folder, f))
    return stale


RUN_MANIFEST = "run.json"
_STAGING, _RETIRED = ".partial-", ".retired-"


def _exchange(a: str, b: str) -> bool:
    """Swap two existing paths in one atomic step (Linux renameat2 RENAME_EXCHANGE); False where the
    system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _siblings(out: str, kind: str) -> list[str]:
    parent, name = os.path.split(os.path.abspath(out))
    prefix = f".{name}{kind}"
    return [os.path.join(parent, f) for f in os.listdir(parent) if f.startswith(prefix)] if os.path.isdir(parent) else []


def recover_run_folder(out: str) -> None:
    """Undo what a killed run left beside ``out``: a retired earlier run put back where a kill came between
    the two renames of a swap, then every staging and retired folder removed."""
    retired = _siblings(out, _RETIRED)
    if not os.path.exists(out) and retired:  # killed between the two renames: the earlier run goes back
        os.replace(max(retired, key=os.path.getmtime), out)
    for path in _siblings(out, _STAGING) + _siblings(out, _RETIRED):
        shutil.rmtree(path, ignore_errors=True)


def holds_run(out: str) -> bool:
    """Whether ``out`` holds a run's outputs (its manifest, or any file)."""
    return os.path.isdir(out) and any(not f.startswith(".") for f in os.listdir(out))


@contextlib.contextmanager
def run_folder(out: str, overwrite: bool = False, what: str = "run",
               record: dict[str, Any] | None = None) -> Iterator[str]:
    """A fresh folder for a run's outputs that appear at ``out`` all at once: yields a staging folder beside
    ``out``; when the block ends without an error, a manifest (``run.json``: the files and their sizes, and
    ``record``: the run's inputs and provenance) is written and the staging folder takes ``out``'s place in one atomic swap (two renames where the system
    has no exchange; ``recover_run_folder`` repairs a kill between them), and the earlier run, if any, is
    removed. A kill at any moment leaves ``out`` holding the earlier run or the new one, never a mix; what a
    killed run left beside it is removed by the next ``run_folder`` of the same ``out``. A folder that holds
    files already is an error unless ``overwrite``."""
    recover_run_folder(out)
    if holds_run(out) and not overwrite:
        raise FileExistsError(f"{out} already holds a {what}; pass --overwrite to replace it, or choose another --out")
    parent, name = os.path.split(os.path.abspath(out))
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(dir=parent, prefix=f".{name}{_STAGING}")
    try:
        yield staging
        files = sorted(f for f in os.listdir(staging) if not f.startswith("."))
        write_json(os.path.join(staging, RUN_MANIFEST),
                   {"files": {f: os.path.getsize(os.path.join(staging, f)) for f in files}, **(record or {})})
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(staging, 0o777 & ~umask)  # mkdtemp's folder is private; a run folder is not
        if os.path.exists(out):
            if not _exchange(staging, out):
                retired = os.path.join(parent, f".{name}{_RETIRED}{os.getpid()}")
                os.replace(out, retired)
                os.replace(staging, out)
                staging = retired
            shutil.rmtree(staging, ignore_errors=True)  # the earlier run, swapped out
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def complete_run(out: str) -> bool:
    """Whether ``out`` holds a whole run written by ``run_folder``: its manifest and every file it lists, at
    the listed size."""
    try:
        with open(os.path.join(out, RUN_MANIFEST)) as f:
            files = json.load(f)["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return all(os.path.isfile(os.path.join(out, n)) and os.path.getsize(os.path.join(out, n)) == s
               for n, s in files.items())
