"""C3PO: goal-conditioned policy learning on ChronoGEM's goal datasets.

Built on ``chronogem`` (imports flow one way: ``c3po`` -> ``chronogem``). The training regime, the
curriculum and the evaluation land with their issues; this package currently exposes nothing.
"""

import chronogem as _chronogem  # noqa: F401  (JAX's memory setting must precede any JAX import)

__all__: list[str] = []
