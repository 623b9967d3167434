"""The class table a policy reads: one frozen, preprocessed word vector per class name.

**Preprocessing** (``vocab.preprocess``): ``raw`` keeps the vectors;
``center`` subtracts the mean vector of a fixed reference set, the household word list
``keys_rl/data/household_words.txt`` (so the result does not depend on which classes are
asked for); ``unit`` L2-normalises every row. The :data:`~keys_rl.world.POSE_TOKEN` row is
always zero.

Example:
    >>> from keys_rl.world.class_table import class_vectors
    >>> class_vectors(["<pose>", "fridge", "living room"]).shape
    torch.Size([3, 50])
"""

from __future__ import annotations

import torch

from keys_rl.world.ontology import POSE_TOKEN
from keys_rl.world.vector_sources import load_vectors, vocab_config
from keys_rl.world.vocab import UnknownWordError, WordVectors, household_words

__all__ = ["class_vectors", "reference_mean"]


def reference_mean(wv: WordVectors) -> torch.Tensor:
    """Mean vector of the household words known to ``wv`` (the ``center`` reference)."""
    rows = [wv.vector(w) for w in household_words() if w in wv]
    if not rows:
        raise UnknownWordError(household_words()[0], wv.source, wv.words)
    return torch.stack(rows).mean(0)


def class_vectors(names: list[str], cfg=None, *, vectors: WordVectors | None = None) -> torch.Tensor:
    """The frozen word vectors of class ``names``, one row each, preprocessed.

    Args:
        names: class names; :data:`POSE_TOKEN` (``"<pose>"``) gives the zero row.
        cfg: the ``vocab`` config (see :func:`~keys_rl.world.load_vectors`); its ``preprocess`` is applied:
            ``raw``, ``center`` (minus the household-word mean) or ``unit`` (L2 rows).
        vectors: already loaded vectors to reuse instead of loading ``cfg``'s source.

    Returns:
        float32 tensor ``[len(names), dim]``.

    Raises:
        UnknownWordError: a name has no vector in the source.

    Example:
        >>> from keys_rl.world.class_table import class_vectors
        >>> y = class_vectors(["<pose>", "keys", "t-shirt"], {"preprocess": "unit"})
        >>> y.norm(dim=1).round(decimals=4)
        tensor([0., 1., 1.])
    """
    cfg = vocab_config(cfg)
    names = list(names)
    wv = vectors if vectors is not None else load_vectors(cfg, words=[n for n in names if n != POSE_TOKEN])
    pose = torch.tensor([n == POSE_TOKEN for n in names], dtype=torch.bool)
    out = torch.zeros(len(names), wv.dim)
    for i, name in enumerate(names):
        if not pose[i]:
            out[i] = wv.vector(name)
    if cfg["preprocess"] == "center":
        out[~pose] -= reference_mean(wv)
    elif cfg["preprocess"] == "unit":
        out[~pose] = torch.nn.functional.normalize(out[~pose], dim=-1)
    return out
