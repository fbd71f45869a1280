"""Output paths: what a command may write, and the folders it makes for it (as ``mkdir -p`` would)."""

from __future__ import annotations

import os

__all__ = ["make_parent", "nearest_existing"]


def nearest_existing(path: str) -> str:
    """The deepest existing path among ``path`` and its ancestors (absolute)."""
    path = os.path.abspath(path)
    while not os.path.exists(path):
        path = os.path.dirname(path)
    return path


def make_parent(path: str) -> str:
    """``path``, its folder made first with any missing parents (nothing when they exist)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    return path
