"""torch's float32 matmul precision, held by a run and given back after it; one name in every config."""

from __future__ import annotations

import pytest
import torch

from chronogem.agents import SACConfig
from chronogem.explorer import ExplorerConfig
from chronogem.precision import PRECISIONS, check, matmul_precision


@pytest.fixture
def highest() -> None:
    before = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("highest")
    yield
    torch.set_float32_matmul_precision(before)


@pytest.mark.usefixtures("highest")
@pytest.mark.parametrize("precision, inside", [("tf32", "high"), ("bf16", "high"), ("fp32", "highest")])
def test_a_gpu_run_holds_its_precision_and_gives_the_setting_back(precision: str, inside: str) -> None:
    # torch.device("cuda") names a GPU without touching one: the setting is a process-wide flag
    with matmul_precision(precision, torch.device("cuda")):
        assert torch.get_float32_matmul_precision() == inside
    assert torch.get_float32_matmul_precision() == "highest"
    with pytest.raises(RuntimeError, match="boom"), matmul_precision(precision, "cuda"):
        raise RuntimeError("boom")
    assert torch.get_float32_matmul_precision() == "highest"


@pytest.mark.usefixtures("highest")
def test_a_cpu_run_leaves_the_setting_alone() -> None:
    with matmul_precision("tf32", "cpu"):
        assert torch.get_float32_matmul_precision() == "highest"


def test_an_unknown_precision_is_refused_by_name_everywhere() -> None:
    assert check("fp32") == "fp32" and set(PRECISIONS) == {"fp32", "tf32", "bf16"}
    with pytest.raises(ValueError, match="precision must be one of fp32, tf32, bf16, got 'fp8'"):
        with matmul_precision("fp8", "cpu"):
            pass
    with pytest.raises(ValueError, match="precision"):
        SACConfig(precision="fp8")
    with pytest.raises(ValueError, match="precision"):  # the density has no bf16 path
        ExplorerConfig(precision="bf16")
    with pytest.raises(TypeError):  # the one name: no second spelling of the same setting
        ExplorerConfig(tf32=True)  # type: ignore[call-arg]
