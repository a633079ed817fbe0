"""A C3PO run's record on disk: ``metrics.csv`` (one row per log interval, fixed columns) and, where
TensorBoard is installed, its event files, both continued from a checkpoint when a run resumes."""

from __future__ import annotations

import csv
import math
import os
from typing import Any

from c3po.config import C3POConfig
from chronogem.files import atomic_file

METRICS = "metrics.csv"
LOSSES = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q", "entropy")


def metric_columns(config: C3POConfig) -> list[str]:
    """The metrics file's columns (fixed, so rows appended after a resume line up)."""
    return (["env_steps", "updates", "episodes", "success_rate", "success_rate_running", "eps", "anneals",
             "episode_return", "episode_length", "diverged", *LOSSES, "env_steps_per_s", "updates_per_s", "time_s"]
            + [f"eval_success@{e:g}" for e in config.eval_eps] + ["eval_min_distance", "eval_final_distance"])


class RunLog:
    """The metrics file and TensorBoard writer of the run in folder ``out``. ``resumed_at``: the env steps
    of the checkpoint a run resumes from (None for a new run); rows and events logged past it (by a run
    that crashed after its checkpoint) are dropped, so the record continues from the checkpoint."""

    def __init__(self, out: str, config: C3POConfig, resumed_at: int | None, tensorboard: bool):
        self.path = os.path.join(out, METRICS)
        self.columns = metric_columns(config)
        rows = []
        if resumed_at is not None and os.path.exists(self.path):
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if float(r.get("env_steps") or math.inf) <= resumed_at]
        atomic_file(self.path, lambda f: self._write_rows(f, rows))
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # TensorBoard is optional: the CSV holds the same numbers
                SummaryWriter = None
            if SummaryWriter is not None:
                self.writer = SummaryWriter(os.path.join(out, "tensorboard"), purge_step=resumed_at)

    def _write_rows(self, f: Any, rows: list[dict[str, Any]]) -> None:
        w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)

    def write(self, record: dict[str, float]) -> None:
        """Append ``record`` (a row of ``columns``; other keys are ignored) to the file and TensorBoard."""
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(record)
        if self.writer is not None:
            step = int(record["env_steps"])
            for name, value in record.items():
                if name != "env_steps" and isinstance(value, (int, float)) and math.isfinite(value):
                    self.writer.add_scalar(f"c3po/{name}", value, step)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()
