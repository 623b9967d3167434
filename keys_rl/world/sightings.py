"""Stale sightings: generated maps that already hold objects of target classes (``env.world.sightings``).

A real map often holds small objects (a cup, a book, a pillow) that the segmenter saw while
mapping. A landmark whose class is the episode's target is a *known instance*: it still
holds the target with probability ``instance_stays`` (:func:`keys_rl.world.spawn.landmark_probs`),
and the furniture spawns by the hidden model as always. :func:`add_sightings` adds such
landmarks to generated layouts so that policies can be trained and evaluated on them:

* per map, ``count`` sightings, each on a *host*: a furniture landmark drawn uniformly among
  those whose class allows some training target (``ontology.targets``; the unseen targets
  never appear in training maps);
* its class: a training target drawn uniformly among those the host's class allows;
* it is seen from the host's first ``edges`` poses (the object lies on that furniture).

The new landmarks take node slots ``[N, N + count)`` and edge slots ``[E, E + count * edges)``;
with ``count = 0`` nothing is drawn, so the generator's maps and random stream stay the paper's.

Example:
    >>> import torch
    >>> from keys_rl.world import Ontology, WorldConfig, generate_layouts
    >>> cfg = WorldConfig(num_poses=30, landmarks_min=5, landmarks_max=8, sightings=2)
    >>> onto = Ontology.load("paper")
    >>> lay = generate_layouts(3, cfg, onto, torch.Generator().manual_seed(0))
    >>> lay["node_class"].shape[-1] == cfg.num_nodes, lay["edge_index"].shape[-1] == cfg.num_edges
    (True, True)
    >>> cls = lay["node_class"][:, -2:]                      # the two sightings of each map
    >>> all(onto.classes[c] in onto.targets for c in cls.flatten().tolist())
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from keys_rl import keys as K
from keys_rl.world.ontology import Ontology

__all__ = ["add_sightings"]


def add_sightings(layouts: TensorDict, count: int, edges: int, ontology: Ontology,
                  generator: torch.Generator) -> TensorDict:
    """``layouts`` with ``count`` stale sightings per map, each seen from up to ``edges`` poses (module docstring).

    Args:
        layouts: ``[n]`` generator layouts (visibility edges stored as (landmark, pose)).
        count: sightings per map; edges: edge slots per sighting.
        ontology: the layouts' ontology (its training targets and their allowed furniture).
        generator: the only source of randomness.
    """
    if count <= 0:
        return layouts
    dev = generator.device
    cls, node, pose = layouts[K.NODE_CLASS], layouts[K.NODE_MASK], layouts[K.POSE_MASK]
    (src, dst), emask = layouts[K.EDGE_INDEX].unbind(1), layouts[K.EDGE_MASK]
    n, N = cls.shape
    targets = ontology.target_ids("seen").to(dev)
    allowed = ontology.allowed.to(dev)[targets]  # [T, C]
    hostable = node & ~pose & (cls < allowed.shape[1]) & allowed.any(0)[cls.clamp_max(allowed.shape[1] - 1)]
    has_host = hostable.any(1, keepdim=True)
    weights = torch.where(has_host, hostable.float(), 1.0)  # a map without a host: its sightings stay empty slots
    host = torch.multinomial(weights, count, replacement=True, generator=generator)  # [n, S]
    C = allowed.shape[1]
    per_target = torch.where(has_host[..., None], allowed.T[cls.gather(1, host).clamp_max(C - 1)].float(), 1.0)
    choice = torch.multinomial(per_target.reshape(n * count, -1), 1, generator=generator).view(n, count)
    sight_cls = torch.where(has_host, targets[choice], 0)
    # the host's (landmark, pose) edges, in slot order: the first `edges` of them
    match = (src[:, None, :] == host[..., None]) & (emask & pose.gather(1, dst))[:, None, :]  # [n, S, E]
    rank = match.long().cumsum(-1) - 1
    keep = match & (rank < edges) & has_host[..., None]
    slot = torch.where(keep, rank, edges)
    seen = torch.zeros(n, count, edges + 1, dtype=torch.long, device=dev)
    seen.scatter_(2, slot, dst[:, None, :].expand(-1, count, -1) * keep)
    used = torch.zeros(n, count, edges + 1, dtype=torch.bool, device=dev).scatter_(2, slot, keep)[..., :edges]
    new_src = (N + torch.arange(count, device=dev))[None, :, None].expand(n, count, edges)
    new_edges = torch.stack([torch.where(used, new_src, 0), seen[..., :edges] * used], 1).reshape(n, 2, -1)
    out = layouts.clone(False)
    out.update({
        K.NODE_CLASS: torch.cat([cls, sight_cls], 1),
        K.NODE_MASK: torch.cat([node, has_host.expand(n, count)], 1),
        K.POSE_MASK: torch.cat([pose, torch.zeros(n, count, dtype=torch.bool, device=dev)], 1),
        K.EDGE_INDEX: torch.cat([layouts[K.EDGE_INDEX], new_edges], 2),
        K.EDGE_MASK: torch.cat([emask, used.reshape(n, -1)], 1),
    })
    if K.EDGE_LENGTH in layouts.keys():
        out.set(K.EDGE_LENGTH, torch.cat([layouts[K.EDGE_LENGTH], torch.zeros(n, count * edges, device=dev)], 1))
    return out
