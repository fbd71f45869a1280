"""Utterances, their meanings, and the noisy channel ``p(g | f, m)``.

A vocabulary is a list of U utterances (the empty string is silence); each
has one meaning in ``0..F-1`` (see ``birl_jax.feedback``). Known utterances
have their meaning from the start, at least one per meaning; the
``n_unknown`` others get theirs from a *meaning table* ``m[..., n_unknown]``.

To express meaning f the teacher picks uniformly among the utterances whose
meaning is f; with probability epsilon the learner hears a uniformly random
utterance instead:

    p(g | f, m) = (1 - epsilon) [m(g) = f] / |{g' : m(g') = f}| + epsilon / U
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from birl_jax.configs import UNKNOWN_WORDS
from birl_jax.feedback import meaning_names
from birl_jax.validation import require_integer

__all__ = ["UNKNOWN_WORDS", "Vocabulary", "all_meaning_tables", "default_vocabulary"]

@dataclasses.dataclass(frozen=True)
class Vocabulary:
    """Utterances with known or unknown meanings (static configuration).

    Attributes:
      utterances: the U utterances.
      known_meanings: per utterance, its meaning index, or -1 where unknown.
      meanings: the F meaning names (action names, CORRECT, WRONG, NONE).
    """

    utterances: tuple[str, ...]
    known_meanings: tuple[int, ...]
    meanings: tuple[str, ...]

    def __post_init__(self):
        if len(self.utterances) != len(self.known_meanings):
            raise ValueError("Vocabulary: utterances and known_meanings differ in length "
                             f"({len(self.utterances)} and {len(self.known_meanings)})")
        seen = set()
        for u in self.utterances:
            if not isinstance(u, str):
                raise ValueError(f"Vocabulary: utterances must be strings, got {u!r}")
            if u in seen:
                raise ValueError(f"Vocabulary: utterance {u!r} appears twice")
            seen.add(u)
        for u, f in zip(self.utterances, self.known_meanings):
            if not -1 <= f < len(self.meanings):
                raise ValueError(f"Vocabulary: meaning index {f} of {u!r} is out of range "
                                 f"[-1, {len(self.meanings)})")
        missing = [name for i, name in enumerate(self.meanings) if i not in self.known_meanings]
        if missing:
            raise ValueError("Vocabulary: every meaning needs at least one known utterance; "
                             f"none for {', '.join(missing)}")

    @classmethod
    def from_pairs(cls, pairs, action_names) -> Vocabulary:
        """From ``[(utterance, meaning name or None), ...]``."""
        meanings = meaning_names(action_names)
        known = []
        for utterance, meaning in pairs:
            if meaning is None:
                known.append(-1)
            elif meaning in meanings:
                known.append(meanings.index(meaning))
            else:
                raise ValueError(f"Vocabulary: meaning {meaning!r} of {utterance!r} is not one of "
                                 f"{', '.join(meanings)} (or null for unknown)")
        return cls(tuple(u for u, _ in pairs), tuple(known), meanings)

    @property
    def num_utterances(self) -> int:
        return len(self.utterances)

    @property
    def num_meanings(self) -> int:
        return len(self.meanings)

    @property
    def unknown_indices(self) -> tuple[int, ...]:
        """Utterance indices of the unknown words, in vocabulary order (the table's columns)."""
        return tuple(i for i, f in enumerate(self.known_meanings) if f < 0)

    @property
    def unknown_utterances(self) -> tuple[str, ...]:
        return tuple(self.utterances[i] for i in self.unknown_indices)

    @property
    def num_unknown(self) -> int:
        return len(self.unknown_indices)

    @property
    def known_counts(self) -> tuple[int, ...]:
        """Per meaning, how many known utterances have it (at least one each)."""
        return tuple(self.known_meanings.count(f) for f in range(self.num_meanings))

    def index(self, utterance: str) -> int:
        try:
            return self.utterances.index(utterance)
        except ValueError:
            raise ValueError(f"utterance {utterance!r} is not in the vocabulary "
                             f"({', '.join(map(repr, self.utterances))})") from None

    def meaning_index(self, name: str) -> int:
        if name not in self.meanings:
            raise ValueError(f"meaning {name!r} is not one of {', '.join(self.meanings)}")
        return self.meanings.index(name)

    def pairs(self) -> list[tuple[str, str | None]]:
        return [(u, None if f < 0 else self.meanings[f]) for u, f in zip(self.utterances, self.known_meanings)]

    def full_meanings(self, table: jax.Array) -> jax.Array:
        """Each utterance's meaning under a table: ``m[..., n_unknown]`` -> ``[..., U]`` int32."""
        table = jnp.asarray(table, jnp.int32)
        known = jnp.asarray(self.known_meanings, jnp.int32)
        full = jnp.broadcast_to(known, table.shape[:-1] + (self.num_utterances,))
        if self.num_unknown == 0:
            return full
        return full.at[..., jnp.asarray(self.unknown_indices)].set(table)

    def emission_probs(self, table: jax.Array, epsilon) -> jax.Array:
        """``p(g | f, m)``: ``m[..., n_unknown]`` -> ``[..., F, U]``, rows summing to one."""
        one_hot = jax.nn.one_hot(self.full_meanings(table), self.num_meanings, dtype=jnp.float32)
        one_hot = jnp.swapaxes(one_hot, -1, -2)  # [..., F, U]
        counts = jnp.sum(one_hot, axis=-1, keepdims=True)
        return (1.0 - epsilon) * one_hot / counts + epsilon / self.num_utterances


def default_vocabulary(action_names, n_unknown: int = 10) -> tuple[Vocabulary, np.ndarray]:
    """The default vocabulary of a task and the true meanings of its unknown words.

    Known: the action names, "ok" (CORRECT), "error" (WRONG) and "" (NONE).
    Unknown: ``n_unknown`` words; word i truly means meaning ``i mod F``, so
    the default ten on the object task (F = 10) are one synonym per meaning.

    Returns:
      ``(vocabulary, true_table[n_unknown])``.
    """
    require_integer("default_vocabulary: n_unknown", n_unknown, low=0)
    meanings = meaning_names(action_names)
    words = [UNKNOWN_WORDS[i] if i < len(UNKNOWN_WORDS) else f"w{i}" for i in range(n_unknown)]
    pairs = [(name, name) for name in action_names]
    pairs += [("ok", "CORRECT"), ("error", "WRONG"), ("", "NONE")]
    pairs += [(w, None) for w in words]
    vocabulary = Vocabulary.from_pairs(pairs, action_names)
    return vocabulary, np.arange(n_unknown, dtype=np.int32) % len(meanings)


def all_meaning_tables(num_unknown: int, num_meanings: int) -> np.ndarray:
    """Every meaning table, ``[F ** n_unknown, n_unknown]`` int32, in lexicographic order."""
    tables = list(itertools.product(range(num_meanings), repeat=num_unknown))
    return np.asarray(tables, np.int32).reshape(len(tables), num_unknown)
