"""How many CPU threads torch computes with when it shares the CPU with JAX.

Torch's CPU kernels run on an OpenMP pool of one thread per core by default. ChronoGEM on the CPU
alternates a JAX step (XLA has its own pool of one thread per core) with a torch fit of a small density
model, and on a small shared machine other jobs hold cores too. An OpenMP parallel region then waits at
its barrier for a thread that the scheduler has put off the core, so each of the fit's thousands of small
kernels can cost a scheduling slice. On a shared 2-core machine (load average 1.4 before the run, 5.6
after it, its own threads included), benchmarks/cpu_threads.py timed a fit step of the maze explorer's density (median of 7) at 0.68 s with one
thread against 5.9 s with torch's default two, and with JAX computing meanwhile at 1.3 s against 41 s
(benchmarks/results/cpu_threads_cpu.md). The price of one thread on an idle machine is small: in a single
round at a load of 1.2, 0.45 s against 0.33 s with two.
"""

from __future__ import annotations

import os

import jax
import torch

# Variables by which a user has chosen the thread count already; a choice made there is kept.
USER_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, else all of them)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def torch_cpu_threads(cpus: int, jax_on_cpu: bool) -> int:
    """Torch's intra-op threads on ``cpus`` CPUs: half of them, at least one, when JAX computes on the CPU
    too (so JAX's pool and torch's together ask for no more threads than there are cores), all of them
    otherwise (torch's own default)."""
    if cpus < 1:
        raise ValueError(f"need at least one CPU, got {cpus}")
    return max(1, cpus // 2) if jax_on_cpu else cpus


def threads_per_process(cpus: int, processes: int) -> int:
    """Torch's intra-op threads in each of ``processes`` processes that share ``cpus`` CPUs (pytest-xdist's
    workers, W ranks on one host): the CPUs shared out, at least one each."""
    if cpus < 1 or processes < 1:
        raise ValueError(f"need at least one CPU and one process, got {cpus} and {processes}")
    return max(1, cpus // processes)


def set_torch_cpu_threads(torch_device: str | torch.device) -> int | None:
    """Apply ``torch_cpu_threads`` for this process when torch computes on the CPU (``torch_device``) and
    the user has not chosen through ``USER_VARIABLES``; returns the count set, or None when left alone (a
    GPU's kernels do not run on the pool). Process-wide: call it once, at the entry point."""
    if torch.device(torch_device).type != "cpu" or any(os.environ.get(v) for v in USER_VARIABLES):
        return None
    threads = torch_cpu_threads(available_cpus(), jax.devices()[0].platform == "cpu")
    torch.set_num_threads(threads)
    return threads
