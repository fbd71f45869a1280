"""Memory refused up front: a command estimates its largest arrays from their shapes and refuses what this
machine cannot hold, naming the size, before any work (the kernel would find out minutes later)."""

from __future__ import annotations

import os

__all__ = ["check_fits", "gib", "machine_bytes"]


def machine_bytes() -> int | None:
    """This machine's physical memory in bytes (None where it cannot be asked)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def gib(size: float) -> str:
    """``size`` bytes as ``"12.3 GiB"``."""
    return f"{size / 2**30:,.1f} GiB"


def check_fits(need: float, what: str, error: type[Exception] = ValueError) -> None:
    """Raise ``error("{what} needs N GiB, more than this machine's M GiB")`` when ``need`` bytes exceed the
    machine's memory (nothing to compare with: no refusal)."""
    have = machine_bytes()
    if have is not None and need > have:
        raise error(f"{what} needs {gib(need)}, more than this machine's {gib(have)}")
