"""ChronoGEM: uniform exploration of resettable environments by inverse-density resampling.

Importing this package configures JAX to allocate GPU memory on demand rather than grabbing most of the
card up front: JAX simulates, torch learns, and both live in one process on one GPU. The setting is only
applied when the user has not chosen JAX's memory behaviour already (any of ``XLA_PYTHON_CLIENT_PREALLOCATE``,
``XLA_PYTHON_CLIENT_MEM_FRACTION`` or ``XLA_PYTHON_CLIENT_ALLOCATOR`` set), and only takes effect if
JAX's backend has not been initialised yet, so import ``chronogem`` before running any JAX computation.

On the CPU, XLA runs one computation on one core, however many the machine has. Importing this package
therefore also asks JAX for one host device per CPU this process may use
(``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``, unless the user's ``XLA_FLAGS`` names it
already), so that a batch of envs sharded over them (``chronogem.envs.batch_placement``, which the SAC
collectors use on a CPU) steps on every core. Unsharded computations still run on the first device, as
before; on a GPU machine the flag changes only the host platform, which JAX does not compute on.

With jaxlib 0.10 it also turns off XLA's CPU fusion emitters (``--xla_cpu_use_fusion_emitters=false``,
unless the user's ``XLA_FLAGS`` names that flag): the older code generator steps 512 hoppers sharded over
two cores faster (``benchmarks/c3po_cpu_speed.py``, rows ``emitters=on`` against the default), and the
results agree to float rounding (``benchmarks/xla_emitters.py``). jaxlib 0.11 has no such flag, and XLA stops the process
on a flag it does not know, so there it is not set.
"""

import os as _os
from importlib import metadata as _metadata

_JAX_MEMORY_VARIABLES = (
    "XLA_PYTHON_CLIENT_PREALLOCATE",
    "XLA_PYTHON_CLIENT_MEM_FRACTION",
    "XLA_PYTHON_CLIENT_ALLOCATOR",
)
if not any(v in _os.environ for v in _JAX_MEMORY_VARIABLES):
    _os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"

_HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"
_FUSION_EMITTERS_FLAG = "--xla_cpu_use_fusion_emitters"


def _jaxlib_minor() -> tuple[int, ...]:
    try:
        return tuple(int(p) for p in _metadata.version("jaxlib").split(".")[:2])
    except (_metadata.PackageNotFoundError, ValueError):
        return ()


def xla_flags(flags: str, cpus: int, jaxlib: tuple[int, ...]) -> str:
    """``flags`` (the user's XLA_FLAGS) with this package's CPU settings added where they name none: one
    host device per CPU, and with jaxlib 0.10 (``jaxlib``: its major and minor version) the fusion
    emitters off."""
    if _HOST_DEVICES_FLAG not in flags:
        flags = f"{flags} {_HOST_DEVICES_FLAG}={cpus}".strip()
    if jaxlib == (0, 10) and _FUSION_EMITTERS_FLAG not in flags:
        flags = f"{flags} {_FUSION_EMITTERS_FLAG}=false".strip()
    return flags


try:
    _cpus = len(_os.sched_getaffinity(0))
except AttributeError:  # not Linux
    _cpus = _os.cpu_count() or 1
_os.environ["XLA_FLAGS"] = xla_flags(_os.environ.get("XLA_FLAGS", ""), _cpus, _jaxlib_minor())

import jax  # noqa: E402  (after the memory setting above, which JAX reads when it starts)

__version__ = "0.1.0"

CACHE_VARIABLE = "CHRONOGEM_JAX_CACHE"


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache, so that MJX's tens of seconds of compilation per model
    and batch shape are paid once per machine rather than once per run (a comparison runs the same
    env step for every method and seed). The folder is ``path``, else ``$CHRONOGEM_JAX_CACHE``, else
    ``$XDG_CACHE_HOME/chronogem/jax`` (``~/.cache/chronogem/jax``); ``CHRONOGEM_JAX_CACHE=off`` turns it
    off, and a cache folder the user gave JAX already (``JAX_COMPILATION_CACHE_DIR``) is kept. Returns the
    folder in use, or None. The command-line tools call this; library users opt in."""
    if path is None and _os.environ.get(CACHE_VARIABLE, "").lower() in ("off", "0", "false", "none"):
        return None
    if path is None and _os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return _os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    folder = path or _os.environ.get(CACHE_VARIABLE) or _os.path.join(base, "chronogem", "jax")
    try:
        _os.makedirs(folder, exist_ok=True)
    except OSError:  # a read-only home: run without the cache rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


from chronogem import bridge, envs  # noqa: E402  (the memory setting must precede JAX's import)

__all__ = ["bridge", "envs", "enable_compilation_cache", "__version__"]
