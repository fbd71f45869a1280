"""The ``birl-jax`` command line: one module per family of commands, each parser beside its handler.

- ``sessions``: ``solve`` (a task for one hypothesis), ``simulate`` (a session log
  with its truth), ``replay`` (the posterior after a log), ``fit`` (the teacher's
  noise and rationality).
- ``learning``: ``run`` (one learning run), ``sweep`` (many, chunk by chunk,
  resumable, over devices and hosts), ``bench`` (the engine's micro-benchmarks).
- ``results``: ``summary``, ``plot``, ``diagnose``, ``merge`` of a sweep's folder.
- ``teach``: a person teaches the learner.
- ``options``: flags from config fields (``birl_jax.options``), one default per
  option, TOML layering; ``runtime``: what is set before JAX starts.

Every option is validated before any JAX work starts; a bad value exits with
status 2 and a message naming the option and what is allowed.
"""

from birl_jax.cli.main import build_parser, main
from birl_jax.cli.options import UsageError

__all__ = ["UsageError", "build_parser", "main"]
