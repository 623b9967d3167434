"""Values computed from a map alone, kept for the next call on the same map (exact: the inputs are compared).

A fixed training layout is the same map at every update, so the parts of the policy
network's forward pass that read only the map and the nodes asked for (the GCN's
normalised class weights :math:`W`, their distinct rows, which nodes each row needs)
come out the same every time. :class:`MapCache` keeps the last few such values per name
(:data:`ENTRIES`: a batch's number of distinct targets, and so the shapes, varies a
little from update to update) with copies of the inputs each was computed from, and
hands one back when the new inputs are equal to its own entry by entry (``torch.equal``:
no hash, no reliance on tensor identity). So a hit returns the very value the
computation would return, bit for bit, and any change of a map, a node id, a dtype or a
device is a miss that recomputes.

Only values that depend on nothing but their inputs may be cached this way (never on
parameters), and callers must not write into them. Inputs above :data:`MAX_ELEMENTS`
entries in all (many distinct maps, as in an evaluation batch) are not cached: copying and
comparing them would cost more than a miss saves.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

__all__ = ["ENTRIES", "MAX_ELEMENTS", "MapCache", "map_cache"]

#: inputs of at most this many entries in all are cached (a paper map and its 1,000 pose ids: about 12,000)
MAX_ELEMENTS = 1 << 18
#: values kept per name, the most recently used first
ENTRIES = 8


class MapCache:
    """A few stored values per name (``entries``), each reused while new inputs equal its own.

    Example:
        >>> import torch
        >>> cache, calls = MapCache(), []
        >>> def weights(x):
        ...     calls.append(1)
        ...     return x * 2.0
        >>> x = torch.arange(3.0)
        >>> a = cache.get("w", (x, 3), lambda: weights(x))
        >>> b = cache.get("w", (x.clone(), 3), lambda: weights(x))  # equal inputs: the stored value
        >>> c = cache.get("w", (x + 1, 3), lambda: weights(x + 1))  # other inputs: computed again
        >>> b is a, len(calls), c.tolist()
        (True, 2, [2.0, 4.0, 6.0])
    """

    def __init__(self, max_elements: int = MAX_ELEMENTS, entries: int = ENTRIES):
        self.max_elements, self.entries = int(max_elements), int(entries)
        self._entries: dict[str, list[tuple[tuple, Any]]] = {}

    def get(self, name: str, inputs: Sequence, compute: Callable[[], Any]) -> Any:
        """``compute()``, or the value stored under ``name`` if it was computed from inputs equal to ``inputs``.

        ``inputs``: the tensors (and plain values, or None) the value depends on, in a fixed order.
        """
        inputs = tuple(inputs)
        size = sum(x.numel() for x in inputs if isinstance(x, Tensor))
        if size > self.max_elements:
            return compute()
        kept = self._entries.setdefault(name, [])
        for k, (stored, value) in enumerate(kept):
            if _equal(stored, inputs):
                kept.insert(0, kept.pop(k))
                return value
        value = compute()
        if torch.is_inference_mode_enabled():  # inference tensors cannot enter a later autograd graph: not kept
            return value
        with torch.no_grad():
            stored = tuple(x.detach().clone() if isinstance(x, Tensor) else x for x in inputs)
        kept.insert(0, (stored, value))
        del kept[self.entries:]
        return value


def map_cache(owner) -> MapCache:
    """``owner``'s :class:`MapCache` (a module's, made on first use): a plain attribute, not state, so it is never saved,
    and a copy of the module (``copy.deepcopy``) starts with a copy of it."""
    cache = owner.__dict__.get("_map_cache")
    if cache is None:
        cache = owner.__dict__["_map_cache"] = MapCache()
    return cache


def _equal(kept: tuple, inputs: tuple) -> bool:
    """Whether two input tuples are equal entry by entry (tensors: same shape, dtype, device and values)."""
    if len(kept) != len(inputs):
        return False
    for a, b in zip(kept, inputs):
        if isinstance(a, Tensor) or isinstance(b, Tensor):
            if not (isinstance(a, Tensor) and isinstance(b, Tensor) and a.shape == b.shape and a.dtype == b.dtype
                    and a.device == b.device and torch.equal(a, b)):
                return False
        elif a != b:
            return False
    return True
