"""The choice of torch's CPU threads beside JAX (chronogem.cpu_threads)."""

from __future__ import annotations

import os

import pytest
import torch

from chronogem import cpu_threads


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_half_the_cpus_beside_jax_on_the_cpu() -> None:
    assert [cpu_threads.torch_cpu_threads(c, jax_on_cpu=True) for c in (1, 2, 3, 16)] == [1, 1, 1, 8]
    assert [cpu_threads.torch_cpu_threads(c, jax_on_cpu=False) for c in (1, 2, 16)] == [1, 2, 16]
    with pytest.raises(ValueError, match="at least one CPU"):
        cpu_threads.torch_cpu_threads(0, jax_on_cpu=True)
    assert cpu_threads.available_cpus() == len(os.sched_getaffinity(0))  # the affinity mask, not the machine's cores


def test_processes_sharing_the_cpus_share_them_out() -> None:
    assert [cpu_threads.threads_per_process(c, p) for c, p in ((2, 2), (2, 3), (16, 2), (16, 3), (1, 1))] == [
        1, 1, 8, 5, 1]
    with pytest.raises(ValueError, match="one process"):
        cpu_threads.threads_per_process(2, 0)


@pytest.mark.usefixtures("restore_threads")
def test_set_torch_cpu_threads_applies_only_to_a_cpu_without_a_user_choice(monkeypatch) -> None:
    """JAX runs on the CPU in the tests: 6 CPUs give torch 3 threads; a GPU device, or a thread count the
    user set through OMP_NUM_THREADS or MKL_NUM_THREADS, leaves torch as it is."""
    for variable in cpu_threads.USER_VARIABLES:
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setattr(cpu_threads, "available_cpus", lambda: 6)
    torch.set_num_threads(2)
    assert cpu_threads.set_torch_cpu_threads("cuda") is None and torch.get_num_threads() == 2
    assert cpu_threads.set_torch_cpu_threads("cpu") == 3 and torch.get_num_threads() == 3
    torch.set_num_threads(2)
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert cpu_threads.set_torch_cpu_threads(torch.device("cpu")) is None and torch.get_num_threads() == 2


def test_xla_flags_add_the_package_cpu_settings_only_where_the_user_named_none() -> None:
    """One host device per CPU; the fusion emitters off with jaxlib 0.10 only (jaxlib 0.11 stops on the
    flag); whatever the user's XLA_FLAGS name already is kept as given."""
    import chronogem

    assert chronogem.xla_flags("", 4, (0, 10)) == ("--xla_force_host_platform_device_count=4 "
                                                   "--xla_cpu_use_fusion_emitters=false")
    assert chronogem.xla_flags("", 4, (0, 11)) == "--xla_force_host_platform_device_count=4"
    assert chronogem.xla_flags("", 4, ()) == "--xla_force_host_platform_device_count=4"
    mine = "--xla_force_host_platform_device_count=1 --xla_cpu_use_fusion_emitters=true"
    assert chronogem.xla_flags(mine, 4, (0, 10)) == mine
    assert chronogem.xla_flags("--xla_dump_to=/tmp/x", 2, (0, 11)) == ("--xla_dump_to=/tmp/x "
                                                                         "--xla_force_host_platform_device_count=2")
