r"""Plausibility of a policy's answers on a map: does the pose it ranks first see furniture the target lives near?

On a real map there is no hidden spawn model to score an answer against, but the ontology
says where each target may spawn (``targets`` / ``unseen_targets``: target -> allowed
furniture). A pose :math:`i` is *plausible* for target :math:`t` when it sees at least one
landmark of a class the target may spawn near,

.. math::
    \text{plausible}(i, t) = \exists\, l \in \mathcal{N}(i):\ \text{allowed}(t, c_l),

and a ranking *hits at k* when one of its ``k`` best poses is plausible. The measure is a
sanity check of the answers, not a success rate: it ignores how likely each furniture is
(an oracle ranks by the spawn probabilities of one hidden model, which a real home does
not have) and it cannot tell two plausible poses apart. Its top-1 hit rate over a group
of targets is the share of the group's targets whose first-ranked pose is plausible.

Targets are grouped into the ontology's ``training`` targets and its ``unseen`` ones; a
target none of whose furniture is on the map has no plausible pose and is left out of the
rates (listed under ``not_applicable``). Landmarks of classes the ontology lacks (a
map's extra classes) are never plausible.

Example:
    >>> import torch
    >>> from keys_rl.world import Ontology, load_map
    >>> onto = Ontology.load("paper")
    >>> m = load_map("examples/apartment.json", onto)
    >>> fridge_first = lambda t: torch.argsort(~plausible_poses(m, onto, "milk"), stable=True)
    >>> r = plausibility(m, onto, fridge_first)
    >>> r["rates"]["training"]["top1"] < 1.0, r["targets"]["milk"]["hits"]
    (True, {'1': True, '3': True})
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from keys_rl.errors import KeysRLError
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.ontology import Ontology

__all__ = ["GROUPS", "format_plausibility", "plausibility", "plausible_poses"]

#: target groups of the report: name -> which ontology section
GROUPS = {"training": "targets", "unseen": "unseen_targets"}


def plausible_poses(smap: SemanticMap, onto: Ontology, target: str) -> torch.Tensor:
    """``[P]`` bool: whether each pose of ``smap`` sees furniture ``target`` may spawn near.

    Args:
        smap: a map loaded with ``onto`` (its class table starts with ``onto.classes``).
        onto: the ontology whose spawn rules (``targets`` / ``unseen_targets``) say what is allowed.
        target: a target or unseen target of ``onto``.

    Example:
        >>> from keys_rl.world import Ontology, load_map
        >>> onto = Ontology.load("paper")
        >>> m = load_map("examples/apartment.json", onto)
        >>> seen = plausible_poses(m, onto, "milk")            # the kitchen poses that see the fridge or table
        >>> [m.pose_ids[i] for i in seen.nonzero().flatten().tolist()]
        ['p09', 'p10', 'p11', 'p12', 'p13', 'p14', 'p15']
    """
    if target not in onto.targets and target not in onto.unseen_targets:
        raise KeysRLError(f"{target!r} is no target of ontology {onto.name!r}, so it has no spawn rules to check "
                          f"answers against. Fix: ask for one of {[*onto.targets, *onto.unseen_targets]}.")
    if list(smap.classes[:len(onto.classes)]) != list(onto.classes):
        raise KeysRLError(f"map {smap.source!r} was loaded with another ontology than {onto.name!r}. "
                          "Fix: load_map(path, ontology) with that ontology.")
    C = len(onto.classes)
    cls = smap.landmark_class_ids
    ok = torch.where(cls < C, onto.allowed[onto.class_id(target), cls.clamp_max(C - 1)], False)
    lm, pose = smap.visibility
    out = torch.zeros(smap.num_poses, dtype=torch.bool)
    return out.index_put_((pose,), ok[lm], accumulate=True) if lm.numel() else out


def plausibility(smap: SemanticMap, onto: Ontology, order_of: Callable[[str], torch.Tensor], *,
                 k: Sequence[int] = (1, 3)) -> dict:
    """Top-k plausibility of a policy's rankings for every target of ``onto`` on ``smap``.

    Args:
        smap: the map, loaded with ``onto``.
        onto: the ontology (its ``targets`` and ``unseen_targets`` are asked for).
        order_of: ``target -> [P]`` pose indices best first (e.g. ``QueryResult.order``).
        k: the cut-offs (default 1 and 3).

    Returns:
        ``{"k": [...], "targets": {name: {"group", "top": [pose ids], "plausible_poses": n,
        "hits": {"1": bool, ...}}}, "rates": {group: {"targets": n, "top1": rate, ...}},
        "not_applicable": [names]}``; a group's rate is ``None`` when none of its targets applies.
    """
    ks = sorted({int(x) for x in k})
    if not ks or ks[0] < 1:
        raise KeysRLError(f"plausibility cut-offs k={list(k)} are invalid: expected positive integers such as (1, 3).")
    targets, skipped = {}, []
    for group, section in GROUPS.items():
        for name in getattr(onto, section):
            ok = plausible_poses(smap, onto, name)
            if not ok.any():
                skipped.append(name)
                continue
            order = torch.as_tensor(order_of(name)).long()
            targets[name] = {"group": group, "top": [smap.pose_ids[i] for i in order[:ks[-1]].tolist()],
                             "plausible_poses": int(ok.sum()),
                             "hits": {str(n): bool(ok[order[:n]].any()) for n in ks}}
    rates = {}
    for group in GROUPS:
        rows = [t for t in targets.values() if t["group"] == group]
        rates[group] = {"targets": len(rows), **{f"top{n}": (sum(t["hits"][str(n)] for t in rows) / len(rows)
                                                           if rows else None) for n in ks}}
    return {"k": ks, "targets": targets, "rates": rates, "not_applicable": skipped}


def format_plausibility(report: dict, title: str = "") -> str:
    """The report as text: one line per target (hits, best poses), then the rates per group."""
    ks = report["k"]
    lines = [title] if title else []
    lines.append(f"{'target':<12} {'group':<9} " + " ".join(f"top{n:<3}" for n in ks) + "  best poses")
    for name, t in report["targets"].items():
        marks = " ".join(f"{'yes' if t['hits'][str(n)] else 'no':<6}" for n in ks)
        lines.append(f"{name:<12} {t['group']:<9} {marks}  {', '.join(map(str, t['top']))}")
    for group, r in report["rates"].items():
        rates = "  ".join(f"top-{n} {r[f'top{n}']:.3f}" if r[f"top{n}"] is not None else f"top-{n} -" for n in ks)
        lines.append(f"{group} targets ({r['targets']}): {rates}")
    if report["not_applicable"]:
        lines.append(f"not applicable (none of their furniture on the map): {', '.join(report['not_applicable'])}")
    return "\n".join(lines)
