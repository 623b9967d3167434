"""Word vectors: class names, their tokens, and :class:`WordVectors`, a frozen name -> vector table.

Every landmark node of a map carries the word vector of its class, pose nodes the zero
vector (the paper, Sec. "Augmenting the Graph Map with Word Vectors"). Where the vectors
come from is :mod:`keys_rl.world.vector_sources`; the preprocessed table a policy reads,
one row per class, is :func:`keys_rl.world.class_vectors`.

**Names with several words** (``"kitchen-table"``, ``"dining table"``, ``"living room"``,
``"t-shirt"``, ``"TV"``). A name is lowercased and its whitespace collapsed. Word-vector
tables then try the whole string as one token first (GloVe and fastText know ``t-shirt``);
otherwise the name is split on ``-``, ``_`` and whitespace and its vector is the mean of
the token vectors:

.. math::

    \\mathbf{y}(w_1\\text{-}\\ldots\\text{-}w_n) = \\frac{1}{n}\\sum_{j=1}^n \\mathbf{y}(w_j)

A missing token raises :class:`UnknownWordError` naming the token and the full name. The
``sentence`` source embeds the lowercased phrase as a whole (``_`` read as a space); it
never splits and knows every name.

Example:
    >>> from keys_rl.world import load_vectors
    >>> wv = load_vectors()                       # bundled GloVe-6B-50d subset
    >>> wv.dim, "kitchen-table" in wv, "flibbertigibbet" in wv
    (50, True, False)
    >>> wv.nearest("jeans", k=1, among=["pants", "keys", "milk"])[0][0]
    'pants'
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from keys_rl.errors import KeysRLError
from keys_rl.world.ontology import POSE_TOKEN

__all__ = ["UnknownWordError", "WordVectors", "household_words", "normalize", "split_name", "tokens_needed"]

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
HOUSEHOLD_WORDS = DATA_DIR / "household_words.txt"
_FIX = (
    "add the word to the vector file, rename the class in the ontology, or pick another "
    "vocabulary (vocab=bundled|glove|fasttext|sentence)"
)


class UnknownWordError(KeysRLError, KeyError):
    """A class name (or one of its tokens) has no vector in the chosen source.

    The message names the word, the full name it came from, the source, the 5 closest
    known words (by spelling, via :mod:`difflib`) and how to fix it.
    """

    def __init__(self, word: str, source: str, known: list[str], name: str | None = None):
        self.word, self.name, self.source = word, name, source
        self.suggestions = _close_words(word, known)
        what = f"{word!r}" if name in (None, word) else f"{word!r} (a token of {name!r})"
        msg = (
            f"No word vector for {what} in the {source}. Closest known words: "
            f"{', '.join(self.suggestions) or '(none)'}. Fix: {_FIX}."
        )
        super().__init__(msg)

    def __str__(self) -> str:  # KeyError would repr() the message
        return self.args[0]

    def __reduce__(self):  # picklable across worker processes
        return type(self), (self.word, self.source, self.suggestions, self.name)



def _close_words(word: str, known: list[str], n: int = 5) -> list[str]:
    pool = known
    if len(pool) > 5000:  # a large vocabulary: only words of the same first letter and a similar length
        pool = [w for w in pool if w[:1] == word[:1] and abs(len(w) - len(word)) <= 3] or pool[:5000]
    return difflib.get_close_matches(word, pool, n=n, cutoff=0.0)


def normalize(name: str) -> str:
    """Lowercases ``name`` and collapses its whitespace: ``" Living  Room"`` -> ``"living room"``."""
    return " ".join(str(name).lower().split())


def split_name(name: str) -> list[str]:
    """The tokens of a name: ``"Kitchen-table"`` -> ``["kitchen", "table"]``."""
    return [t for t in re.split(r"[-_\s]+", normalize(name)) if t]


def tokens_needed(names: Iterable[str]) -> set[str]:
    """Every token a table lookup of ``names`` may touch: whole names without spaces, and parts."""
    out = set()
    for name in names:
        out.update([normalize(name)] if " " not in normalize(name) else [])
        out.update(split_name(name))
    out.discard(POSE_TOKEN)
    return out


@lru_cache(maxsize=1)
def _household_words() -> tuple[str, ...]:
    lines = HOUSEHOLD_WORDS.read_text(encoding="utf-8").splitlines()
    return tuple(normalize(w) for w in lines if w.strip() and not w.lstrip().startswith("#"))


def household_words() -> list[str]:
    """The reference word list (``keys_rl/data/household_words.txt``): rooms, furniture, objects.

    It covers every class of ``conf/ontology/paper.yaml``, fixes the rows of the bundled
    table and is the reference set of ``preprocess=center``.

    Example:
        >>> from keys_rl.world.vocab import household_words
        >>> "kitchen-table" in household_words() and "toothbrush" in household_words()
        True
    """
    return list(_household_words())


class WordVectors:
    """A frozen table of word vectors with the multi-word rule of this module.

    Args:
        words: the known tokens (or phrases, for a sentence encoder).
        vectors: array-like ``[len(words), dim]``.
        source: a human-readable description, e.g. ``"bundled GloVe-6B-50d table"``.
        encoder: optional ``callable(list[str]) -> array [n, dim]`` used for names not in
            the table; they are then embedded as a whole (never split) and remembered.

    Attributes:
        source (str): where the vectors come from.
        dim (int): vector size.
        words (list[str]): the known words.

    Example:
        >>> import torch
        >>> from keys_rl.world.vocab import WordVectors
        >>> wv = WordVectors(["dining", "table"], torch.eye(2), source="toy table")
        >>> wv.vector("Dining-Table")
        tensor([0.5000, 0.5000])
        >>> wv.nearest("table", k=1)
        [('dining', 0.0)]
    """

    def __init__(self, words: Iterable[str], vectors, source: str, encoder=None):
        self.words = [str(w) for w in words]
        self._vectors = torch.as_tensor(np.asarray(vectors, dtype=np.float32)).reshape(len(self.words), -1)
        self._index = {}
        for i, w in enumerate(self.words):
            self._index.setdefault(w, i)
        self.source, self.dim, self._encoder = source, int(self._vectors.shape[1]), encoder

    def __len__(self) -> int:
        return len(self.words)

    def __repr__(self) -> str:
        return f"WordVectors(source={self.source!r}, words={len(self)}, dim={self.dim})"

    def __contains__(self, name: str) -> bool:
        try:
            self._lookup(name)
        except UnknownWordError:
            return False
        return True

    def vector(self, name: str) -> torch.Tensor:
        """The float32 vector ``[dim]`` of ``name`` (multi-word rule applied).

        Raises:
            UnknownWordError: the name or one of its tokens has no vector.
        """
        return self._lookup(name).clone()

    def _lookup(self, name: str) -> torch.Tensor:
        key = normalize(name)
        if key in self._index:
            return self._vectors[self._index[key]]
        if self._encoder is not None and key:
            self._add([key], self._encoder([key.replace("_", " ")]))
            return self._vectors[-1]
        parts = split_name(key)
        missing = [p for p in parts if p not in self._index]
        if missing or not parts:
            raise UnknownWordError(missing[0] if missing else key, self.source, self.words, name=key)
        return self._vectors[[self._index[p] for p in parts]].mean(0)

    def _add(self, words: list[str], vectors) -> None:
        new = torch.as_tensor(np.asarray(vectors, dtype=np.float32)).reshape(len(words), self.dim)
        for w in words:
            self._index.setdefault(w, len(self.words))
            self.words.append(w)
        self._vectors = torch.cat([self._vectors, new])

    def nearest(self, name_or_vec, k: int = 5, among: list[str] | None = None) -> list[tuple[str, float]]:
        """The ``k`` words with the highest cosine similarity to a name or a vector.

        Args:
            name_or_vec: a name (excluded from the answer) or a vector ``[dim]``.
            k: how many to return.
            among: candidate names (default: every known word).

        Returns:
            ``[(word, cosine), ...]``, most similar first.
        """
        if isinstance(name_or_vec, str):
            query, skip = self.vector(name_or_vec), normalize(name_or_vec)
        else:
            query, skip = torch.as_tensor(name_or_vec, dtype=torch.float32), None
        if among is None:
            names, mat = list(self.words), self._vectors
        else:
            names = list(among)
            mat = torch.stack([self._lookup(w) for w in names]) if names else self._vectors[:0]
        sims = torch.nn.functional.cosine_similarity(mat, query[None], dim=-1)
        order = sims.topk(min(len(names), k + 1)).indices.tolist()
        return [(names[i], float(sims[i])) for i in order if normalize(names[i]) != skip][:k]

