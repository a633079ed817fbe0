"""The arithmetic of torch's float32 matrix products on a GPU, one name for every learner.

``torch.set_float32_matmul_precision`` is process-wide, so no constructor sets it: the entry points that
run work (``Explorer.run``, ``agents.run_loop``, C3PO's ``Trainer.run``) hold ``matmul_precision`` for the
duration of the run and put the previous setting back after it. Kernels keep the precision they were
traced or captured with, and every compilation and CUDA-graph capture here happens lazily on first use,
inside the run. Code that calls a learner's ``update`` or an explorer's ``step`` itself holds the context
itself (``with matmul_precision("tf32", device): ...``).
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import torch

# Full float32, TF32 tensor cores, or bf16 autocast (float32 weights and optimiser state, bf16 products;
# the learner's autocast, ``SAC._autocast``). On a CPU fp32 and tf32 compute in float32; bf16 is the
# learner's autocast there too.
PRECISIONS = ("fp32", "tf32", "bf16")

# torch's name of the float32 matmul setting each precision runs under (bf16's products are bf16
# themselves; the float32 ones beside them may use TF32).
_TORCH_SETTING = {"fp32": "highest", "tf32": "high", "bf16": "high"}


def check(precision: str) -> str:
    """``precision`` if it is one of ``PRECISIONS``; else a ValueError naming them."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    return precision


@contextlib.contextmanager
def matmul_precision(precision: str, device: torch.device | str) -> Iterator[None]:
    """Within the block, torch's float32 matrix products on ``device`` run at ``precision`` (on a GPU;
    a CPU's setting is left alone); the setting in force before is restored after."""
    check(precision)
    if torch.device(device).type != "cuda":
        yield
        return
    before = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(_TORCH_SETTING[precision])
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(before)
