"""Eager checks of user-facing values, with messages that name the field and what is allowed.

One place for the checks every config, task and command line needs, so that
the same value is refused with the same words everywhere::

    require_integer("LearnerConfig.n_reward", 0, low=1)
    # ValueError: LearnerConfig.n_reward must be an integer >= 1, got 0
"""

from __future__ import annotations

import sys
from collections.abc import Iterable

import numpy as np

__all__ = ["is_integer", "is_traced", "require_choice", "require_integer", "require_interval", "require_positive"]


def is_traced(value) -> bool:
    """True for a JAX tracer (a value being differentiated or jitted), checked where it was made, not here; never
    imports JAX (a value cannot be a tracer before JAX is imported)."""
    jax = sys.modules.get("jax")
    return jax is not None and isinstance(value, jax.core.Tracer)


def is_integer(value) -> bool:
    """True for a Python or NumPy integer (never a bool)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def require_integer(label: str, value, low: int | None = None, high: int | None = None, *,
                    none_ok: bool = False, bounds: str | None = None, error: type[Exception] = ValueError):
    """``value`` as an int if it is an integer in ``low..high`` (or None with ``none_ok``), else raise.

    The message reads ``{label} must be [None or ]an integer {bounds}, got {value!r}``;
    ``bounds`` defaults to ``>= low`` or ``in low..high``.
    """
    if none_ok and value is None:
        return None
    if is_integer(value) and (low is None or value >= low) and (high is None or value <= high):
        return int(value)
    if bounds is None:
        bounds = f"in {low}..{high}" if high is not None else (f">= {low}" if low is not None else "")
    prefix = "None or " if none_ok else ""
    raise error(f"{label} must be {prefix}an integer {bounds}".rstrip() + f", got {value!r}")


def require_choice(label: str, value, allowed: Iterable, *, error: type[Exception] = ValueError):
    """``value`` if it is one of ``allowed``, else raise naming them all."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise error(f"{label} must be one of {', '.join(map(str, allowed))}, got {value!r}")
    return value


def require_interval(label: str, value, low: float, high: float, *, error: type[Exception] = ValueError):
    """``value`` if ``low <= value <= high`` (NaN is refused), else raise."""
    if not low <= value <= high:
        raise error(f"{label} must be in [{low:g}, {high:g}], got {value!r}")
    return value


def require_positive(label: str, value, *, error: type[Exception] = ValueError):
    """``value`` if ``value > 0`` (NaN is refused), else raise."""
    if not value > 0:
        raise error(f"{label} must be > 0, got {value!r}")
    return value
