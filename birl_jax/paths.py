"""Files: the output paths a command may write, the folders it makes for them (as ``mkdir -p`` would), and
the one reader of the ``.npz`` files it is given (never a pickle)."""

from __future__ import annotations

import os
import zipfile

import numpy as np

__all__ = ["make_parent", "nearest_existing", "read_npz"]

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip's first bytes (an empty one: its end record)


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


def read_npz(path: str) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` file at ``path``; ``ValueError`` saying in one line what the file is instead
    (no zip, truncated, an object array: never loaded, since unpickling could run code). ``OSError`` as raised."""
    with open(path, "rb") as f:
        if f.read(4) not in _ZIP_MAGIC:
            raise ValueError("not a NumPy .npz file (a zip of .npy arrays, as numpy.savez writes)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {}
            for name in data.files:
                try:
                    arrays[name] = data[name]
                except ValueError as err:
                    if "allow_pickle" not in str(err):
                        raise
                    raise ValueError(f"its array {name} holds Python objects, which are never loaded (unpickling "
                                     "could run code): save numbers") from None
            return arrays
    except (EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"damaged or truncated ({err})") from None
