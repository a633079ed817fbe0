"""The folder a C3PO run owns: claimed before anything is built (a new run in a folder that holds none, a
resumed run from its checkpoint, or ``overwrite``), and written into atomically: ``checkpoint.pt`` and the
``policy.pt`` that belongs to it, ``config.json``. With several processes every one reads the folder (several
hosts need a shared file system), all agree before going on, and rank 0 alone writes."""

from __future__ import annotations

import os
import shutil
from typing import Any, Callable

import torch

from c3po.checkpoint import CHECKPOINT, load_checkpoint
from c3po.policy import POLICY_FILE, policy_env_steps
from chronogem.distributed import Dist
from chronogem.files import atomic_file, check_output_folder, holds_run, remove_stale_temporaries, write_json


class RunFolder:
    """One run's folder ``out`` (see the module docstring); ``check_output_folder`` runs at once."""

    def __init__(self, out: str, dist: Dist | None = None):
        check_output_folder(out)
        self.out = out
        self.dist = dist
        self.is_main = dist is None or dist.rank == 0
        self.checkpoint_path = os.path.join(out, CHECKPOINT)
        self.policy_path = os.path.join(out, POLICY_FILE)

    def claim(self, resume: bool, overwrite: bool, check: Callable[[dict[str, Any]], None]) -> dict[str, Any] | None:
        """The checkpoint to resume from (``resume``; ``check`` raises where it is not this run's), or None for
        a new run in a folder that holds none (or, with ``overwrite``, in place of the one there). Every process
        agrees before the first collective, so an error on one stops all."""
        if resume and overwrite:
            raise ValueError("resume and overwrite exclude each other")
        saved, error = None, None
        try:
            if resume:
                saved = load_checkpoint(self.checkpoint_path)
                check(saved)
            elif os.path.exists(self.checkpoint_path) and not overwrite:
                raise FileExistsError(f"{self.out} already holds a C3PO run ({CHECKPOINT}); resume it, pass "
                                      "--overwrite to replace it, or use another folder")
            elif holds_run(self.out) and not overwrite:
                raise FileExistsError(f"{self.out} already holds files but no {CHECKPOINT} (another command's output, or "
                                      "a run stopped before its first checkpoint); pass --overwrite to replace them, "
                                      "or use another folder")
        except (FileNotFoundError, FileExistsError, ValueError) as err:
            error = err
        if self.dist is not None and self.dist.any(error is not None) and error is None:
            raise RuntimeError(f"another process could not start the run in {self.out} (see its error)")
        if error is not None:
            raise error
        if self.is_main and overwrite and not resume and os.path.isdir(self.out):
            shutil.rmtree(self.out)  # --overwrite: the earlier run goes (every process checked the folder first)
        return saved

    def tidy(self) -> None:
        """Remove what a killed write left (``atomic_write``'s temporaries); rank 0, before the run writes."""
        if self.is_main:
            remove_stale_temporaries(self.out)

    def write_config(self, record: dict[str, Any]) -> None:
        """``config.json`` (rank 0): the run's env, its overrides, its engine and its config."""
        os.makedirs(self.out, exist_ok=True)
        if self.is_main:
            write_json(os.path.join(self.out, "config.json"), record, default=str)

    def save(self, checkpoint: dict[str, Any] | None, policy: Callable[[], dict[str, Any]]) -> None:
        """Write ``checkpoint`` (rank 0's gathered checkpoint; None on the other ranks) and then the policy
        of the same state (``policy()``), each atomically. A kill between the two renames leaves the previous
        policy, which records its env_steps: a resume rewrites it (``policy_steps``). Every process calls
        it; none goes on before the files are in place, or all stop if they are not."""
        error = None
        if checkpoint is not None:
            try:
                atomic_file(self.checkpoint_path, lambda f: torch.save(checkpoint, f), mode="wb")
                self.save_policy(policy())
            except OSError as err:  # disk full, permissions: every process must hear of it, not wait
                error = err
        if self.dist is not None and self.dist.any(error is not None) and error is None:
            raise RuntimeError(f"rank 0 could not write the checkpoint in {self.out}")
        if error is not None:
            raise error

    def save_policy(self, policy: dict[str, Any]) -> None:
        """``policy.pt`` (rank 0), atomically."""
        if self.is_main:
            atomic_file(self.policy_path, lambda f: torch.save(policy, f), mode="wb")

    def policy_steps(self) -> int | None:
        """The env steps the folder's ``policy.pt`` was saved at; None without a readable one."""
        return policy_env_steps(self.policy_path)
