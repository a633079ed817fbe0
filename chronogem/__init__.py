"""ChronoGEM: uniform exploration of resettable environments by inverse-density resampling.

Importing this package configures JAX to allocate GPU memory on demand rather than grabbing most of the
card up front: JAX simulates, torch learns, and both live in one process on one GPU. The setting is only
applied when the user has not chosen JAX's memory behaviour already (any of ``XLA_PYTHON_CLIENT_PREALLOCATE``,
``XLA_PYTHON_CLIENT_MEM_FRACTION`` or ``XLA_PYTHON_CLIENT_ALLOCATOR`` set), and only takes effect if
JAX's backend has not been initialised yet, so import ``chronogem`` before running any JAX computation.
"""

import os as _os

_JAX_MEMORY_VARIABLES = (
    "XLA_PYTHON_CLIENT_PREALLOCATE",
    "XLA_PYTHON_CLIENT_MEM_FRACTION",
    "XLA_PYTHON_CLIENT_ALLOCATOR",
)
if not any(v in _os.environ for v in _JAX_MEMORY_VARIABLES):
    _os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"

__version__ = "0.1.0"

from chronogem import bridge, envs  # noqa: E402  (the memory setting must precede JAX's import)

__all__ = ["bridge", "envs", "__version__"]
