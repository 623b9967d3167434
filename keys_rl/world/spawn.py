r"""Where an environment's hidden model puts the targets, and what an oracle knows of it.

An environment's hidden spawn model ``P [C, C]`` (:func:`keys_rl.world.environment`) gives,
for a target class :math:`t` and a furniture class :math:`c`, the probability
:math:`P(t \mid c)` that a landmark of class :math:`c` holds an instance of :math:`t`. Every
landmark spawns every allowed target independently. Over one map, with :math:`c_l` the
class of landmark :math:`l` and :math:`\mathcal{N}(i)` the landmarks seen from pose
:math:`i`:

* landmark :math:`l` holds :math:`t` with probability :math:`p_l = P(t \mid c_l)`, poses
  hold nothing (:func:`landmark_probs`); a landmark of class :math:`t` itself (a *known
  instance*: a real map's cup, a stale sighting of :mod:`keys_rl.world.sightings`) holds
  it with :math:`p_l = s`, ``WorldConfig.instance_stays`` (the paper's world has none);
  landmarks of a map's *extra* classes (outside the ontology, :mod:`keys_rl.world.maps`:
  ``P`` has no row for them) hold nothing, and so do, on fixed
  layouts, landmarks that no pose sees (an object there could never be found, so an
  episode whose only instances sat there would be unsolvable: :class:`SpawnSampler`);
* the map holds at least one instance of :math:`t` with probability
  :math:`1 - \prod_l (1 - p_l)` (:func:`presence_probs`);
* pose :math:`i` sees an instance with probability

  .. math::
      p_i = 1 - \prod_{l \in \mathcal{N}(i)} (1 - p_l)

  (:func:`oracle_prob`, the ``oracle`` baseline's score; landmarks already known to be
  empty are left out of the product), and the paper's oracle read literally scores
  :math:`\max_{l \in \mathcal{N}(i)} p_l`, the single most likely landmark
  (:func:`oracle_paper`).

:class:`SpawnSampler` draws the episodes' targets and objects with that law. Visibility is
given as an edge list of (landmark, pose) pairs: a map's ``visibility``
(:class:`~keys_rl.world.SemanticMap`) or the packed ``lm_src`` / ``lm_dst`` of
:func:`keys_rl.envs.landmark_edges`.

Example:
    >>> import torch
    >>> p_lm = torch.tensor([0.5, 0.2])                # two landmarks
    >>> lm, pose = torch.tensor([0, 1, 1]), torch.tensor([0, 0, 1])  # pose 0 sees both, pose 1 sees landmark 1
    >>> p = p_lm[lm]                                    # per visibility edge
    >>> oracle_prob(torch.log1p(-p), pose, 2).round(decimals=4).tolist()  # 1 - 0.5 * 0.8, 1 - 0.8
    [0.6000000238418579, 0.20000000298023224]
    >>> oracle_paper(p, pose, 2).tolist()                                 # max(0.5, 0.2), 0.2
    [0.5, 0.20000000298023224]
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor

from keys_rl import keys as K
from keys_rl.errors import KeysRLError, check_int
from keys_rl.masks import rows_any
from keys_rl.world.generator import WorldConfig, environment
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.ontology import Ontology
from keys_rl.world.visibility import visible_from

__all__ = ["SpawnSampler", "draw_until_any", "landmark_probs", "oracle_paper", "oracle_prob", "presence_probs", "map_oracle_scores"]


def landmark_probs(node_class: Tensor, pose_mask: Tensor, models: Tensor, targets: Tensor,
                   instance_stays: float = 0.0) -> Tensor:
    """``P(target | class of node)`` of every target on every node: ``p_l`` on landmarks, 0 on poses.

    Class ids beyond the models' ``C`` classes (a map's extra classes) are never spawn sites: 0.
    A landmark of the target's own class (a known instance) holds it with ``instance_stays``.

    Args:
        node_class: ``[n, N]`` class ids of the nodes.
        pose_mask: ``[n, N]`` bool, the pose nodes.
        models: ``[n, C, C]`` hidden spawn models of the rows.
        targets: ``[T]`` class ids of the target set.
        instance_stays: the probability that a known instance still holds its target
            (``WorldConfig.instance_stays``; 0: no evidence, as ``P(t | t) = 0``).

    Returns:
        ``[n, T, N]`` float.
    """
    cls = torch.where(pose_mask | (node_class >= models.shape[-1]), 0, node_class)  # class 0 never holds a target
    prob = models[:, targets].gather(2, cls[:, None].expand(-1, len(targets), -1))
    if instance_stays:
        known = (node_class[:, None, :] == targets[:, None]) & ~pose_mask[:, None, :]
        prob = prob.masked_fill(known, instance_stays)
    return prob


def presence_probs(prob: Tensor) -> Tensor:
    """``1 - prod(1 - prob)`` over the last dimension: the probability of at least one success.

    With ``prob`` of :func:`landmark_probs`: the probability that the map holds at least one
    instance of each target (``[n, T, N] -> [n, T]``).
    """
    return -torch.expm1(torch.log1p(-prob).sum(-1))


def draw_until_any(prob: Tensor, generator: torch.Generator) -> Tensor:
    """Bernoulli draws of ``prob [n, K]``, each row conditioned on at least one success.

    Rejection sampling: rows without a success are drawn again. Every row needs a
    positive probability somewhere (else it never ends): check that first.
    """
    out = torch.rand(prob.shape, generator=generator, device=prob.device) < prob
    redo = ~rows_any(out)
    while redo.any():
        rows = redo.nonzero().squeeze(-1)
        out[rows] = torch.rand((len(rows), prob.shape[1]), generator=generator, device=prob.device) < prob[rows]
        redo = ~rows_any(out)
    return out


def oracle_prob(log_miss: Tensor, pose: Tensor, num_nodes: int) -> Tensor:
    r"""The probability that a pose sees an instance: :math:`1 - \prod_e (1 - p_e)` over its visibility edges.

    Args:
        log_miss: ``[..., E]`` :math:`\log(1 - p_e)` of each (landmark, pose) edge, ``p_e``
            the probability that its landmark holds the target; 0 for padding and for
            landmarks known to be empty.
        pose: ``[..., E]`` int64, the pose node of each edge.
        num_nodes: ``N``, the nodes of the result.

    Returns:
        ``[..., N]`` float: 0 (never -0.0) on nodes that are no edge's pose.
    """
    miss = torch.zeros((*pose.shape[:-1], num_nodes), dtype=log_miss.dtype, device=log_miss.device)
    return 0.0 - torch.expm1(miss.scatter_add(-1, pose, log_miss))  # (0 - x, not -x: no -0.0 where nothing is seen)


def oracle_paper(prob: Tensor, pose: Tensor, num_nodes: int) -> Tensor:
    """The paper's oracle score of a pose: the largest ``p_e`` of its visibility edges (0 without one).

    Args:
        prob: ``[..., E]`` probability that the edge's landmark holds the target (0 for padding).
        pose: ``[..., E]`` int64, the pose node of each edge.
        num_nodes: ``N``, the nodes of the result.

    Returns:
        ``[..., N]`` float.
    """
    best = torch.zeros((*pose.shape[:-1], num_nodes), dtype=prob.dtype, device=prob.device)
    return best.scatter_reduce(-1, pose, prob, "amax")


def _seen_landmarks(layouts: TensorDictBase) -> Tensor:
    """``[M, N]`` bool: the landmarks of ``layouts`` that some pose sees (an end of a landmark–pose edge, stored in
    either direction)."""
    pose, (src, dst) = layouts[K.POSE_MASK], layouts[K.EDGE_INDEX].unbind(1)
    link = layouts[K.EDGE_MASK] & (pose.gather(1, src) != pose.gather(1, dst))
    return visible_from(pose, src, dst, link) | visible_from(pose, dst, src, link)


class SpawnSampler:
    """Draws episodes' targets and target objects by the hidden spawn models.

    Every landmark spawns every allowed target independently; an episode's target is
    uniform among the classes with at least one instance in its map. Only the chosen
    class's objects matter, so :meth:`draw` samples the same joint law in three steps:
    which classes are present (:func:`presence_probs`), the target among them, then its
    objects conditioned on at least one instance (:func:`draw_until_any`).

    Args:
        models: ``[M, C, C]`` hidden spawn models, one per environment id of the bank.
        targets: ``[T]`` class ids of the target set.
        target_set: the target set's name, for messages (``"seen"`` or ``"unseen"``).
        layouts: ``[M]`` the ids' fixed layouts, or ``None`` for fresh layouts given at
            every draw (the generator's, where every landmark is seen from its anchor pose).
            Their probabilities are computed here, once: a landmark that no pose sees holds
            nothing, and each layout is checked to hold some target.
        first_landmark: with fresh layouts, the slot of their first landmark (the
            generator's layouts hold their poses in slots ``[0, num_poses)``).
        instance_stays: the probability that a known instance (a landmark of the target's
            class) still holds the target (:func:`landmark_probs`).

    Raises:
        KeysRLError: a fixed layout has no visibility link at all, or it (or, at a draw, a
            fresh one) cannot hold any target.
    """

    def __init__(self, models: Tensor, targets: Tensor, target_set: str, layouts: TensorDictBase | None = None,
                 first_landmark: int = 0, instance_stays: float = 0.0):
        self.models, self.targets, self.target_set = models, targets, target_set
        self.instance_stays = float(instance_stays)
        self.fixed, self.first_landmark = layouts is not None, first_landmark
        if self.fixed:
            seen = _seen_landmarks(layouts)
            if not rows_any(seen).all():
                raise KeysRLError(
                    f"{int((~rows_any(seen)).sum())} of the {len(seen)} fixed layouts have no visibility link: no pose "
                    "sees any landmark, so no target could ever be found. Fix: give the map 'visibility' records "
                    "({\"landmark\": ..., \"pose\": ...}: which poses see which furniture).")
            lm_prob = landmark_probs(layouts[K.NODE_CLASS], layouts[K.POSE_MASK], models, targets,
                                     self.instance_stays) * seen[:, None]
            self._bank_probs = (lm_prob, presence_probs(lm_prob))
            if not (self._bank_probs[1] > 0).any(-1).all():  # checked once here, not at every draw
                raise self.no_target_error("target class")
            # the nodes that can hold an object in some map of the bank: the only ones a draw is made for
            self._spawn_cols = rows_any((lm_prob > 0).flatten(0, 1).T).nonzero().squeeze(-1)

    def draw(self, generator: torch.Generator, bank: Tensor, layouts: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """The target and its objects of new episodes: ``(choice [n], spawned [n, N], prob [n, N])``.

        Args:
            generator: the generator every number is drawn from.
            bank: ``[n]`` int64, each row's index in the bank (its hidden model; with fixed
                layouts also its layout).
            layouts: ``[n]`` the rows' layouts.

        Returns:
            The chosen target's index in ``targets``, the nodes holding one of its objects,
            and their probabilities ``P(target | node)``.
        """
        n, N = layouts.batch_size[0], layouts[K.NODE_CLASS].shape[-1]
        if not self.fixed:  # fresh generator layouts: landmarks live in slots [first_landmark, N)
            P = self.first_landmark
            lm_prob = landmark_probs(layouts[K.NODE_CLASS][:, P:], layouts[K.POSE_MASK][:, P:], self.models[bank],
                                     self.targets, self.instance_stays)  # [n, T, L]
            p_present = presence_probs(lm_prob)  # [n, T]
            if not (p_present > 0).any(-1).all():
                raise self.no_target_error("target class")
            present = draw_until_any(p_present, generator)
        else:  # fixed layouts: both precomputed per environment id (each id's map was checked to hold a target)
            lm_prob, p_present = self._bank_probs
            present = draw_until_any(p_present[bank], generator)
        device = present.device
        choice = torch.rand(present.shape, generator=generator, device=device).masked_fill_(~present, -1).argmax(-1)
        # a present class has P(present) > 0, so some landmark holds it with P > 0: the draw below cannot fail
        if not self.fixed:  # the objects' draws: landmark slots only (poses never hold one)
            prob = lm_prob[torch.arange(n, device=device), choice]  # [n, N - P]
            spawned = torch.nn.functional.pad(draw_until_any(prob, generator), (P, 0))
            prob = torch.nn.functional.pad(prob, (P, 0))  # [n, N]
        else:
            prob, cols = lm_prob[bank, choice], self._spawn_cols
            spawned = torch.zeros(n, N, dtype=torch.bool, device=device)
            spawned[:, cols] = draw_until_any(prob[:, cols], generator)
        return choice, spawned, prob

    def target_probs(self, bank: Tensor, layouts: TensorDictBase) -> tuple[Tensor, Tensor]:
        """``(prob [n, T, N], presence [n, T])``: every target's ``P(target | node)`` on the rows' maps, as
        :meth:`draw` spawns them (0 on landmarks no pose sees of fixed layouts), and its presence probability."""
        if self.fixed:
            return self._bank_probs[0][bank], self._bank_probs[1][bank]
        prob = landmark_probs(layouts[K.NODE_CLASS], layouts[K.POSE_MASK], self.models[bank], self.targets,
                              self.instance_stays)
        return prob, presence_probs(prob)

    def no_target_error(self, what: str) -> KeysRLError:
        """The error for maps that cannot hold any ``what`` of the target set."""
        return KeysRLError(
            f"some maps cannot hold any {self.target_set} {what}: none of their furniture seen from a pose appears "
            "in the ontology's spawn rules. Use more landmarks (env.world.landmarks_min), another ontology, or, "
            "for a map file, furniture of the ontology's spawn rules seen from some pose."
        )


def map_oracle_scores(m: SemanticMap, onto: Ontology, cid: int, name: str, kind: str, env_id,
                      instance_stays: float = WorldConfig.instance_stays) -> torch.Tensor:
    """``[P]`` scores of a map's poses for target class ``cid`` (``name``) under environment ``env_id``'s hidden model.

    ``kind``: ``"oracle"`` (:func:`oracle_prob`, the exact probability that the pose sees an
    instance) or ``"oracle_paper"`` (:func:`oracle_paper`). Classes outside the ontology are
    never spawn sites; a landmark of class ``cid`` (a known instance) holds it with
    ``instance_stays``. Refuses a target the ontology gives no spawn rules.
    """
    targets = [*onto.targets, *onto.unseen_targets]
    if name not in targets:
        raise KeysRLError(
            f"--policy {kind} reads the hidden spawn model P(target | furniture) of a generator environment, which "
            f"ontology {onto.name!r} defines only for its target classes ({', '.join(targets)}); {name!r} is not one "
            "of them, so there is no oracle answer. Fix: ask for one of those, or use a learned policy "
            "(--checkpoint), which reads any word with a vector."
        )
    check_int(env_id, "env id", minimum=0, expected="a non-negative integer", fix="e.g. --env-id 0")
    _, models = environment(env_id, WorldConfig(), onto)
    cls = m.landmark_class_ids[None]  # extra classes: never spawn sites (landmark_probs)
    p_lm = landmark_probs(cls, torch.zeros_like(cls, dtype=torch.bool), models, torch.tensor([cid]),
                          instance_stays)[0, 0]
    lm, pose = m.visibility
    p = p_lm[lm]
    if kind == "oracle":
        return oracle_prob(torch.log1p(-p), pose, m.num_poses)
    return oracle_paper(p, pose, m.num_poses)
