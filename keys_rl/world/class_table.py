"""The class table a policy reads: one frozen, preprocessed word vector per class name.

**Preprocessing** (``vocab.preprocess``): ``raw`` keeps the vectors;
``center`` subtracts the mean vector of a fixed reference set, the household word list
``keys_rl/data/household_words.txt`` (so the result does not depend on which classes are
asked for); ``unit`` L2-normalises every row. The :data:`~keys_rl.world.POSE_TOKEN` row is
always zero.

**Matching by name** (:func:`match_class_vectors`): a trained policy's table is rebuilt for
another class list, e.g. an ontology with new unseen targets or furniture. Classes the policy
knows keep their stored rows (bit for bit, in the new order); new classes get their rows from
the policy's own vocabulary, which must reproduce the stored rows (so new words live in the
space the policy was trained in); a class it cannot embed is refused by name.

Example:
    >>> from keys_rl.world.class_table import class_vectors
    >>> class_vectors(["<pose>", "fridge", "living room"]).shape
    torch.Size([3, 50])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from keys_rl.errors import KeysRLError

from keys_rl.world.ontology import POSE_TOKEN
from keys_rl.world.vector_sources import load_vectors, vocab_config
from keys_rl.world.vocab import UnknownWordError, WordVectors, household_words, normalize

__all__ = ["class_vectors", "match_class_vectors", "reference_mean"]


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


def match_class_vectors(stored: torch.Tensor, known: Sequence[str], classes: Sequence[str],
                        cfg=None) -> tuple[torch.Tensor, tuple[str, ...]]:
    """A policy's class table ``stored`` (rows named ``known``) rebuilt for ``classes``, matched by class name.

    The one place where a trained class table meets another class list (evaluation on a user's
    ontology, extra map classes, query words). The vocabulary is read only when some class is new.

    Args:
        stored: ``[C, d]`` the policy's ``class_vectors`` buffer.
        known: the ``C`` class names of its rows (the checkpoint's ontology classes).
        classes: the class list wanted, in its own order (e.g. another ontology's ``classes``).
        cfg: the policy's ``vocab`` config (source, path, preprocessing) that gives new rows.

    Returns:
        ``(table [len(classes), d], new)``: rows of known names are the stored rows, bit for bit
        (``stored`` itself when ``classes == known``); ``new`` names the classes ``known`` lacks.

    Raises:
        KeysRLError: some new classes have no vector (the message names all of them and their
            closest known words), or the vocabulary does not reproduce the stored rows.

    Example:
        >>> base = class_vectors(["<pose>", "sofa", "keys"])
        >>> table, new = match_class_vectors(base, ["<pose>", "sofa", "keys"], ["<pose>", "wallet", "keys", "sofa"])
        >>> new, bool((table[3] == base[1]).all())
        (('wallet',), True)
    """
    known, classes = list(known), list(classes)
    if len(known) != stored.shape[0]:
        raise KeysRLError(f"the class table has {stored.shape[0]} rows but {len(known)} class names were given for it.")
    index = {name: i for i, name in enumerate(known)}
    new = tuple(dict.fromkeys(n for n in classes if n not in index))
    if classes == known:
        return stored, ()
    if not new:
        return stored[torch.tensor([index[n] for n in classes], dtype=torch.long, device=stored.device)], ()
    cfg = vocab_config(cfg)
    wv = load_vectors(cfg, words=[n for n in [*known, *new] if n != POSE_TOKEN])
    _check_embeddable(new, wv)
    fresh = class_vectors([*known, *new], cfg, vectors=wv).to(stored.device)
    if fresh.shape[1] != stored.shape[1] or not torch.allclose(fresh[:len(known)], stored, atol=1e-5, rtol=1e-4):
        raise KeysRLError(
            f"the vocabulary {cfg['source']!r} (path {cfg['path']!r}, preprocess {cfg['preprocess']!r}) gives "
            "different vectors for the policy's own classes than the ones stored in its checkpoint, so the new "
            f"classes {list(new)} would be embedded in another space. Fix: point the vector file to the one the "
            "policy was trained with (keys_rl.evaluate eval.vectors=FILE, keys_rl.query --vectors FILE)."
        )
    rows = {**{n: stored[i] for n, i in index.items()}, **{n: fresh[len(known) + j] for j, n in enumerate(new)}}
    return torch.stack([rows[n] for n in classes]), new


def _check_embeddable(names: Sequence[str], wv: WordVectors) -> None:
    """Raises a :class:`KeysRLError` naming every name of ``names`` that ``wv`` has no vector for."""
    missing = {}
    for name in names:
        try:
            wv.vector(name)
        except UnknownWordError as err:
            token = f" (its token {err.word!r} has none)" if err.word != normalize(name) else ""
            missing[name] = f"{name!r}{token}: {', '.join(err.suggestions) or '(none)'}"
    if missing:
        raise KeysRLError(
            f"the classes {list(missing)} have no word vector in the {wv.source}, the vocabulary the policy reads, "
            f"so the policy cannot be asked about them. Closest known words: {'; '.join(missing.values())}. Fix: "
            "rename those classes to words the vocabulary knows (e.g. one of the closest known words or a synonym), "
            "or use a policy trained with a larger vocabulary (vocab=glove or vocab=fasttext know many more words)."
        )
