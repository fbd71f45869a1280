"""Labelled signal sets: the shared recordings, user files and synthetic data of a given quality.

A signal set is ``X [n, d]`` float features and ``Y [n]`` labels ``1..C``, class ``c`` the frame's
``c``-th meaning (feedback: 1 correct, 2 incorrect; guidance: 1..4 up, down, right, left), the layout of
``../shared/data/grizou/*.npz``. ``--signals`` names a file of that layout or
``synthetic:d=2,quality=0.9-1.0[,n=200][,seed=0]``: C Gaussian classes in ``d`` dimensions, ``n`` signals
each, whose separation is tuned (bisection) until the 10-fold accuracy of the Gaussian decoder falls in
the quality range (the thesis's artificial datasets).

Quality is measured as the thesis does: 10-fold cross-validated accuracy of the decoder (shrinkage 0.5)
trained on the true labels (``cross_validated_accuracy``).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.paths import read_npz

__all__ = ["MAX_ABS_SIGNAL", "MIN_PER_MEANING", "SignalSet", "SignalsError", "cross_validated_accuracy",
           "load_signals", "parse_synthetic", "synthetic_signals"]

MAX_ABS_SIGNAL = 1e12  # a feature beyond this overflows the decoder's float32 sums of squares (1e38 gave NaN)
MIN_PER_MEANING = 5  # fewer signals of a meaning than this cannot feed a 10-fold accuracy nor a session


class SignalsError(ValueError):
    """A signal set that cannot be used (the message names the problem in one line)."""


class SignalSet(NamedTuple):
    """``signals [n, d]`` float32, ``meanings [n]`` int32 in ``0..C-1`` (the file's labels minus one)."""

    signals: np.ndarray
    meanings: np.ndarray
    spec: str

    @property
    def dim(self) -> int:
        return self.signals.shape[1]

    def class_indices(self, num_meanings: int) -> tuple[np.ndarray, np.ndarray]:
        """``(indices [C, n_max] int32, counts [C] int32)``: each meaning's rows, padded with its first."""
        rows = [np.flatnonzero(self.meanings == c) for c in range(num_meanings)]
        width = max(len(r) for r in rows)
        table = np.stack([np.concatenate([r, np.full(width - len(r), r[0])]) for r in rows]).astype(np.int32)
        return table, np.asarray([len(r) for r in rows], np.int32)


def _real_numbers(array: np.ndarray) -> bool:
    """Whether ``array`` holds real numbers (integers or floats; not booleans, complex numbers or text)."""
    return array.dtype.kind in "iuf"


def check_signals(signals, labels, num_meanings: int, spec: str) -> SignalSet:
    """Validate ``X``, ``Y`` for a frame of ``num_meanings`` meanings; raise ``SignalsError`` in one line naming
    the array and the problem (nothing is cast silently: no NumPy warning reaches the user)."""
    signals, labels = np.asarray(signals), np.asarray(labels)
    where = f"--signals: {spec}:"
    if signals.ndim != 2 or labels.ndim != 1 or signals.shape[0] != labels.shape[0]:
        raise SignalsError(f"{where} X must be [n, d] and Y [n], got X {signals.shape} and Y {labels.shape}")
    if signals.shape[1] == 0:
        raise SignalsError(f"{where} X must have at least one feature, got X {signals.shape}")
    if not _real_numbers(signals):
        raise SignalsError(f"{where} X must hold real numbers, got {signals.dtype} ({signals.dtype.kind!r} kind)")
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~np.isfinite(signals) | (np.abs(signals.astype(np.float64)) > MAX_ABS_SIGNAL)
    if bad.any():
        row, column = (int(i) for i in np.argwhere(bad)[0])
        raise SignalsError(f"{where} X must hold finite numbers (no NaN or inf) within +-{MAX_ABS_SIGNAL:g} (the "
                           f"decoder sums their squares in float32); X[{row}, {column}] is "
                           f"{float(signals[row, column])!r}")
    if not _real_numbers(labels) or (labels.dtype.kind == "f" and not np.all(np.isfinite(labels)
                                                                            & (labels == np.round(labels)))):
        raise SignalsError(f"{where} Y must hold integer labels 1..{num_meanings}, got {labels.dtype} values")
    present = {int(label) for label in np.unique(labels)}  # plain ints: the message prints 0, not np.int64(0)
    if not present <= set(range(1, num_meanings + 1)):
        raise SignalsError(f"{where} Y's labels {sorted(present)} do not fit the frame's {num_meanings} meanings "
                           f"(allowed: 1..{num_meanings})")
    counts = np.bincount(labels.astype(int) - 1, minlength=num_meanings)
    if counts.min() < MIN_PER_MEANING:
        raise SignalsError(f"{where} too few signals: meaning {int(counts.argmin()) + 1} has {int(counts.min())}, "
                           f"at least {MIN_PER_MEANING} per meaning are needed")
    return SignalSet(signals.astype(np.float32), labels.astype(np.int32) - 1, spec)


def parse_synthetic(spec: str) -> dict:
    """``synthetic:d=2,quality=0.9-1.0[,n=200][,seed=0]`` -> its fields (errors name the key)."""
    fields = {"d": 2, "quality": (0.9, 1.0), "n": 200, "seed": 0}
    body = spec.split(":", 1)[1] if ":" in spec else ""
    for part in filter(None, (p.strip() for p in body.split(","))):
        key, _, value = part.partition("=")
        if key not in fields:
            raise SignalsError(f"--signals: {spec}: unknown key {key!r}; allowed: d, quality, n, seed")
        try:
            if key == "quality":
                low, _, high = value.partition("-")
                fields[key] = (float(low), float(high or low))
            else:
                fields[key] = int(value)
        except ValueError:
            raise SignalsError(f"--signals: {spec}: {key}={value!r} is not a number") from None
    low, high = fields["quality"]
    if not 0.0 < low <= high <= 1.0:
        raise SignalsError(f"--signals: {spec}: quality must be a range LOW-HIGH within (0, 1], got {low}-{high}")
    if fields["d"] < 1 or fields["n"] < MIN_PER_MEANING:
        raise SignalsError(f"--signals: {spec}: d must be >= 1 and n >= {MIN_PER_MEANING}")
    return fields


def with_quality(spec: str, quality: str) -> str:
    """The synthetic ``spec`` with its quality range replaced by ``quality`` (``"0.5-0.55"``), every key written."""
    fields = parse_synthetic(f"{spec},quality={quality}" if ":" in spec else f"{spec}:quality={quality}")
    low, high = fields["quality"]
    return f"synthetic:d={fields['d']},quality={low:g}-{high:g},n={fields['n']},seed={fields['seed']}"


def cross_validated_accuracy(data: SignalSet, num_meanings: int, *, folds: int = 10, shrink: float = 0.5,
                             seed: int = 0) -> float:
    """The decoder's ``folds``-fold cross-validated accuracy on the true labels (stratified folds; the pooled
    prior of each fold's training signals)."""
    rng = np.random.default_rng(seed)
    fold_of = np.empty(len(data.meanings), np.int32)
    for c in range(num_meanings):
        rows = np.flatnonzero(data.meanings == c)
        fold_of[rng.permutation(rows)] = np.arange(len(rows)) % folds
    right = _fold_predictions(data.signals, np.eye(num_meanings, dtype=np.float32)[data.meanings], fold_of, folds,
                              shrink)
    return float(np.mean(np.asarray(right)))


def _fold_predictions(signals, labels, fold_of, folds: int, shrink: float):
    """Whether each signal's held-out prediction is right ``[n]`` (one program for every fold)."""
    right = _all_folds(jnp.asarray(signals, jnp.float32), jnp.asarray(labels), jnp.asarray(fold_of), folds, shrink)
    return np.asarray(right)[fold_of, np.arange(len(fold_of))]


@functools.partial(jax.jit, static_argnums=(3, 4))
def _all_folds(signals, labels, fold_of, folds: int, shrink: float):
    """``[folds, n]``: each signal's prediction right, by the decoder trained without fold ``k``."""
    from birl_jax.signals import decoder

    def fold(k):
        train = (fold_of != k).astype(signals.dtype)[:, None]
        pooled = decoder.fit_stats(signals, train)
        prior = decoder.prior_of("pooled", decoder.Stats(pooled.count[0], pooled.mean[0], pooled.scatter[0]),
                                 signals.shape[1])
        log_t = decoder.log_predictive(decoder.fit_stats(signals, labels * train), prior, signals[None], shrink)
        return log_t.argmax(axis=0) == labels.argmax(axis=1)

    return jax.vmap(fold)(jnp.arange(folds))


def synthetic_signals_bytes(num_meanings: int, per_class: int, dim: int, folds: int = 10) -> int:
    """Bytes the making of a synthetic set holds at once: its noise and points in float64, then the 10 folds'
    decoders over every signal (class densities, masks and per-signal scatters in float32)."""
    total = num_meanings * per_class
    return total * dim * 8 * 3 + folds * total * (num_meanings + dim * dim + 2) * 4


def synthetic_signals(spec: str, num_meanings: int) -> SignalSet:
    """A synthetic set: ``num_meanings`` Gaussian classes (random means on a sphere, random covariances),
    their spread scaled by bisection until the 10-fold accuracy lies in the spec's quality range; below what the
    covariances alone give (about 0.8 for two 2-D classes), the classes' means coincide and their covariances are
    drawn together instead (at chance, 0.5 for two, the classes are one distribution)."""
    from birl_jax.memory import check_fits

    fields = parse_synthetic(spec)
    low, high = fields["quality"]
    dim, per_class = fields["d"], fields["n"]
    check_fits(synthetic_signals_bytes(num_meanings, per_class, dim), f"--signals: {spec}: making {num_meanings} "
               f"x {per_class} signals of {dim} features and their 10-fold accuracy", SignalsError)
    rng = np.random.default_rng(fields["seed"])
    directions = rng.normal(size=(num_meanings, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    mixing = rng.normal(size=(num_meanings, dim, dim)) / np.sqrt(dim) + np.eye(dim)
    noise = rng.normal(size=(num_meanings, per_class, dim))
    labels = np.repeat(np.arange(1, num_meanings + 1), per_class)

    def make(separation: float) -> SignalSet:
        points = separation * directions[:, None, :] + np.einsum("cij,cnj->cni", mixing, noise)
        return check_signals(points.reshape(-1, dim), labels, num_meanings, spec)

    def make_alike(likeness: float) -> SignalSet:  # no separation, the classes' covariances that much apart
        shared = mixing.mean(axis=0)
        points = np.einsum("cij,cnj->cni", shared + likeness * (mixing - shared), noise)
        return check_signals(points.reshape(-1, dim), labels, num_meanings, spec)

    found = _bisect(make, 0.0, 64.0, num_meanings, low, high)
    if found[0] is None and found[1] > high:  # the covariances alone tell the classes apart: make them alike
        found = _bisect(make_alike, 0.0, 1.0, num_meanings, low, high)
    data, accuracy = found
    if data is not None:
        return data
    raise SignalsError(f"--signals: {spec}: no separation gives a 10-fold accuracy in {low}-{high} "
                       f"(reached {accuracy:.3f}); widen the range")


def _bisect(make: Callable[[float], SignalSet], near: float, far: float, num_meanings: int, low: float,
            high: float) -> tuple[SignalSet | None, float]:
    """``(make(x), its accuracy)`` for an ``x`` in ``[near, far]`` (accuracy growing with ``x``) whose 10-fold
    accuracy lies in ``low``-``high``, near its middle; ``(None, the last accuracy)`` if none is found."""
    target = (low + high) / 2
    for _ in range(40):
        middle = (near + far) / 2
        data = make(middle)
        accuracy = cross_validated_accuracy(data, num_meanings)
        if low <= accuracy <= high and (abs(accuracy - target) < 0.01 or high - low < 0.02):
            return data, accuracy
        near, far = (middle, far) if accuracy < target else (near, middle)
    return (data if low <= accuracy <= high else None), accuracy


def load_signals(spec: str, num_meanings: int) -> SignalSet:
    """The signal set ``--signals`` names: an ``.npz`` file with ``X [n, d]`` and ``Y [n]``, or ``synthetic:...``."""
    if spec.startswith("synthetic"):
        return synthetic_signals(spec, num_meanings)
    if not os.path.isfile(spec):
        raise SignalsError(f"--signals: no file {spec} (give an .npz with X [n, d] and Y [n], or synthetic:d=..)")
    try:
        arrays = read_npz(spec)
    except (OSError, ValueError) as err:
        raise SignalsError(f"--signals: cannot read {spec}: {err}") from None
    missing = [name for name in ("X", "Y") if name not in arrays]
    if missing:
        raise SignalsError(f"--signals: {spec} has no {' or '.join(missing)} array (it holds "
                           f"{', '.join(arrays) or 'nothing'}); expected X [n, d] and Y [n] labels 1..C")
    return check_signals(arrays["X"], arrays["Y"].reshape(-1) if arrays["Y"].ndim == 2 and 1 in arrays["Y"].shape
                         else arrays["Y"], num_meanings, spec)
