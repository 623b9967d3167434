r"""Ask a policy "where are the keys?" on a map file: ranked poses, and a picture.

A query takes a map (:mod:`keys_rl.world.maps`), a target word and a policy, and scores
every pose node of the map:

* a **learned policy** (a checkpoint of :mod:`keys_rl.checkpoint`, or an actor): the
  probability that the policy picks the pose as its *first* goal, the softmax of its
  logits over the pose nodes,

  .. math::
      \pi(i \mid \text{map}, t) = \frac{\exp f_i}{\sum_{j \in \text{poses}} \exp f_j};

* ``oracle``: the probability that the pose sees at least one instance of the target,
  :math:`1 - \prod_{l \in \mathcal{N}(i)} (1 - P(t \mid c_l))`, under the hidden spawn
  model :math:`P` of a generator environment id (the env's ``oracle_prob`` at the start
  of an episode);
* ``oracle_paper``: :math:`\max_{l \in \mathcal{N}(i)} P(t \mid c_l)`, the most likely
  single landmark (the env's ``oracle_paper``);
* ``random``: :math:`1 / P` for every pose.

**Any word.** The GCN reads word vectors only, so a learned policy can be asked about
any word its vocabulary has — an ontology target, an unseen target of the ontology
(``wallet``), or a word that is no class at all (``passport``). The map's class table
is extended with the word (:meth:`SemanticMap.with_classes
<keys_rl.world.maps.SemanticMap.with_classes>`) and the network's frozen class table
with the word's vector, taken from the checkpoint's own vocabulary config
(``payload["vocab"]``: source, file, preprocessing) and checked to reproduce the stored
rows. A word without a vector is an error that names the closest known words. The
oracles need the hidden spawn model, which exists only for the ontology's target
classes.

Command line::

    python -m keys_rl.query --map examples/apartment.json --target keys --policy oracle
    python -m keys_rl.query --map examples/apartment.json --target wallet \
        --checkpoint outputs/train/<date>/<time>/policy.pt --top 5 --plot wallet.png

The table lists rank, pose id (from the file), score, room and the landmarks the pose
sees; ``--json`` prints the same as JSON. User errors end with one paragraph on stderr
and exit status 2.

Example:
    >>> from keys_rl.world import load_map
    >>> from keys_rl.query import rank
    >>> m = load_map("examples/apartment.json", "paper")
    >>> best = rank(m, "keys", "oracle", top=3)
    >>> [r["rank"] for r in best], sorted(best[0])
    ([1, 2, 3], ['index', 'landmarks', 'pose', 'probability', 'rank', 'room'])
"""

from __future__ import annotations

import argparse
import copy
import difflib
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from keys_rl import keys as K
from keys_rl.baselines import BASELINES
from keys_rl.errors import KeysRLError
from keys_rl.world import SemanticMap, load_map
from keys_rl.world import Ontology

__all__ = ["QueryResult", "extended_class_vectors", "plot_query", "query", "rank", "main"]

#: what the score of each kind of policy means (shown by the CLI and the plot)
MEANING = {
    "learned": "probability of the first goal (softmax of the policy's logits over the poses)",
    "oracle": "probability that the pose sees an instance of {target} (hidden spawn model of environment {env_id})",
    "oracle_paper": "largest spawn probability of {target} at one landmark seen (hidden model of environment {env_id})",
    "random": "uniform over the poses",
}


@dataclass
class QueryResult:
    """The scores of one query.

    Attributes:
        map (SemanticMap): the map, its class table extended with the target if needed.
        target (str): the target as it appears in the class table.
        target_id (int): its row in ``map.classes``.
        kind (str): ``"learned"``, ``"oracle"``, ``"oracle_paper"`` or ``"random"``.
        policy (str): a description (checkpoint path or baseline name).
        probabilities (Tensor): ``[P]`` float32 score of every pose (pose order of the map).
        logits (Tensor | None): ``[P]`` the learned policy's logits, else None.
        env_id (int | None): environment id of the oracles' hidden spawn model.
        target_status (str): ``"training target"``, ``"unseen target"`` (the ontology's
            held-out targets), ``"ontology class"`` (a furniture class) or
            ``"new word"`` (appended to the class table).
    """

    map: SemanticMap
    target: str
    target_id: int
    kind: str
    policy: str
    probabilities: torch.Tensor
    logits: torch.Tensor | None = None
    env_id: int | None = None
    target_status: str = ""

    @property
    def meaning(self) -> str:
        return MEANING[self.kind].format(target=self.target, env_id=self.env_id)

    def order(self) -> torch.Tensor:
        """``[P]`` pose indices, best first (ties in map order)."""
        return torch.sort(-self.probabilities.double(), stable=True).indices

    def ranking(self, top: int | None = None) -> list[dict]:
        """The ranked poses: ``rank``, ``pose`` (id from the file), ``index``, ``probability``,
        ``room``, ``landmarks`` (``[{"id", "class"}]`` seen from the pose) and, for a learned
        policy, ``logit``."""
        m = self.map
        seen: list[list[int]] = [[] for _ in range(m.num_poses)]
        for j, i in m.visibility.t().tolist():
            seen[i].append(j)
        order = self.order().tolist()
        if top is not None:
            order = order[:top]
        out = []
        for r, i in enumerate(order, start=1):
            row = {
                "rank": r,
                "pose": m.pose_ids[i],
                "index": i,
                "probability": float(self.probabilities[i]),
                "room": m.pose_rooms[i] if m.pose_rooms else None,
                "landmarks": [{"id": m.landmark_ids[j], "class": m.landmark_classes[j]} for j in seen[i]],
            }
            if self.logits is not None:
                row["logit"] = float(self.logits[i])
            out.append(row)
        return out


# ------------------------------------------------------------------ policies
def _is_path_like(text: str) -> bool:
    return text.endswith((".pt", ".pth", ".ckpt")) or "/" in text or "\\" in text


def _payload_ontology(payload: dict, path) -> Ontology:
    stored = payload.get("ontology") or {}
    name = stored.get("name")
    try:
        onto = Ontology.load(name)
    except Exception as err:  # noqa: BLE001 - any failure: the user must name the ontology
        raise KeysRLError(
            f"checkpoint {str(path)!r} was trained with ontology {name!r}, which cannot be loaded here ({err}). "
            "Fix: pass the ontology file with --ontology PATH (Python: ontology=...)."
        ) from None
    return onto


def _learned(policy, ontology, vocab):
    """``(net, description, ontology, vocab spec, checkpoint classes or None)`` for a learned policy."""
    from keys_rl.checkpoint import load_checkpoint, load_policy, vocab_spec
    from keys_rl.nn import GCNPolicyNet, policy_net

    if isinstance(policy, (str, Path)):
        path = Path(policy).expanduser()
        payload = load_checkpoint(path)
        onto = _ontology(ontology) if ontology is not None else _payload_ontology(payload, path)
        actor = load_policy(path, ontology=onto)
        return policy_net(actor), str(policy), onto, vocab_spec(payload["vocab"]), list(payload["ontology"]["classes"])
    try:
        net = policy if isinstance(policy, GCNPolicyNet) else policy_net(policy)
    except TypeError:
        raise KeysRLError(
            f"policy {type(policy).__name__} is neither a baseline name ({', '.join(BASELINES)}), a checkpoint "
            "path, nor an actor holding a keys_rl GCNPolicyNet."
        ) from None
    meta = getattr(policy, "checkpoint", None) or {}
    spec = vocab_spec(vocab if vocab is not None else meta.get("vocab"))
    classes = list(meta["ontology"]["classes"]) if "ontology" in meta else None
    return net, type(policy).__name__, _ontology(ontology or "paper"), spec, classes


def _ontology(ontology) -> Ontology:
    return ontology if isinstance(ontology, Ontology) else Ontology.load(ontology or "paper")


def extended_class_vectors(stored: torch.Tensor, classes: Sequence[str], vocab) -> torch.Tensor:
    """The network's class table ``stored [C, d]`` followed by the vectors of ``classes[C:]``.

    The new rows come from ``vocab`` (the checkpoint's ``vocab`` config: source, path,
    preprocessing), which must reproduce the stored rows, so that the new words live in
    the space the policy was trained in.

    Args:
        stored: ``[C, d]`` the network's ``class_vectors`` buffer.
        classes: the full class table; its first ``C`` names are the stored rows.
        vocab: a ``vocab`` config (mapping or source name) or ``None`` (bundled).

    Returns:
        ``[len(classes), d]`` float32.

    Raises:
        KeysRLError: a new word has no vector (the message names it and the closest known
            words), or the vocabulary does not reproduce the stored rows.

    Example:
        >>> from keys_rl.world import class_vectors
        >>> base = class_vectors(["<pose>", "sofa", "keys"])
        >>> extended_class_vectors(base, ["<pose>", "sofa", "keys", "wallet"], None).shape
        torch.Size([4, 50])
    """
    from keys_rl.world import UnknownWordError, class_vectors

    C = stored.shape[0]
    classes = list(classes)
    if len(classes) <= C:
        return stored
    try:
        table = class_vectors(classes, vocab).to(stored.device)
    except UnknownWordError as err:
        word = classes[-1] if err.name is None else err.name
        token = f" (its token {err.word!r} has none)" if err.word != word else ""
        raise KeysRLError(
            f"the word {word!r} has no word vector in the {err.source}{token}, the vocabulary the policy reads, "
            f"so the policy cannot be asked about it. Closest known words: {', '.join(err.suggestions) or '(none)'}. "
            "Fix: ask for one of them or for a synonym the vocabulary knows (vocab=glove or vocab=fasttext "
            "checkpoints know many more words)."
        ) from None
    if table.shape[1] != stored.shape[1] or not torch.allclose(table[:C], stored, atol=1e-5, rtol=1e-4):
        raise KeysRLError(
            f"the vocabulary {vocab!r} gives different vectors for the policy's own classes than the ones stored in "
            "its checkpoint, so a new word would be embedded in another space. Fix: make vocab.path point to the "
            "vector file the policy was trained with."
        )
    return torch.cat([stored, table[C:]])


def _target_status(onto: Ontology, name: str, cid: int) -> str:
    if name in onto.targets:
        return "training target"
    if name in onto.unseen_targets:
        return "unseen target"
    return "ontology class" if cid < len(onto.classes) else "new word"


def query(map, target: str, policy, *, env_id: int = 0, ontology=None, vocab=None) -> QueryResult:
    """Scores every pose of ``map`` for ``target`` under ``policy`` (see the module docstring).

    Args:
        map: a :class:`~keys_rl.world.maps.SemanticMap` (loaded with the policy's ontology)
            or the path of a map file.
        target: the target word or phrase (``"keys"``, ``"wallet"``, ``"t-shirt"``).
        policy: a baseline name (``"oracle"``, ``"oracle_paper"``, ``"random"``), the path
            of a policy checkpoint, or an actor / :class:`~keys_rl.nn.GCNPolicyNet`.
        env_id: environment id of the hidden spawn model (oracles only).
        ontology: the ontology (default: the checkpoint's; ``"paper"`` otherwise).
        vocab: vocabulary config for an actor without checkpoint metadata (default: bundled).

    Returns:
        A :class:`QueryResult`.

    Raises:
        KeysRLError: unknown policy or file, a map that breaks the format, a target with
            no word vector, an oracle asked about a non-target word.
    """
    if not isinstance(target, str) or not target.strip():
        raise KeysRLError(f"target {target!r} is invalid: expected a word such as 'keys'.")
    kind = policy if isinstance(policy, str) and policy in BASELINES else "learned"
    if kind == "learned" and isinstance(policy, (str, Path)) and not Path(policy).expanduser().is_file():
        text = str(policy)
        if _is_path_like(text):
            raise KeysRLError(f"checkpoint {text!r} does not exist. Fix: pass the policy.pt of a training run "
                              "(outputs/train/<date>/<time>/policy.pt) or a baseline (--policy oracle).")
        close = difflib.get_close_matches(text, BASELINES, n=1)
        raise KeysRLError(f"policy {text!r} is neither a baseline ({', '.join(BASELINES)}) nor a checkpoint file. "
                          + (f"Did you mean {close[0]!r}?" if close else "Fix: --policy oracle or --checkpoint FILE."))
    if kind == "learned":
        net, description, onto, vocab_cfg, ckpt_classes = _learned(policy, ontology, vocab)
    else:
        net, description, onto, vocab_cfg, ckpt_classes = None, kind, _ontology(ontology), None, None
    smap = _load(map, onto, vocab_cfg if kind == "learned" else False)
    extended = smap.with_classes([target])
    cid = extended.class_id(target)
    name = extended.classes[cid]
    status = _target_status(onto, name, cid)
    P = smap.num_poses
    logits = None
    if kind == "learned":
        if ckpt_classes is not None and list(extended.classes[:len(ckpt_classes)]) != ckpt_classes:
            raise KeysRLError("the map's class table does not start with the checkpoint's classes; load the map with "
                              "the checkpoint's ontology.")
        table = extended_class_vectors(net.class_vectors, extended.classes, vocab_cfg)
        if table.shape[0] != net.num_classes:
            net = copy.deepcopy(net)
            net.class_vectors = table
        lay = extended.to_layout().to(net.class_vectors.device)
        pose = lay[K.POSE_MASK]
        with torch.no_grad():
            out = net(lay[K.NODE_CLASS], lay[K.EDGE_INDEX], lay[K.EDGE_MASK],
                      torch.tensor([cid], device=pose.device), pose)
        logits = out[0][pose[0]].float().cpu()
        probs = torch.softmax(logits, 0)
    elif kind == "random":
        probs = torch.full((P,), 1.0 / P)
    else:
        probs = _oracle_scores(extended, onto, cid, name, kind, env_id)
    return QueryResult(extended, name, cid, kind, description, probs, logits,
                       env_id if kind in ("oracle", "oracle_paper") else None, status)


def _load(map_, onto: Ontology, vocab) -> SemanticMap:
    if isinstance(map_, SemanticMap):
        if list(map_.classes[:len(onto.classes)]) != list(onto.classes):
            raise KeysRLError(f"map {map_.source!r} was loaded with another ontology than the policy's "
                              f"({onto.name!r}). Fix: load_map(path, ontology) with the policy's ontology.")
        return map_
    return load_map(str(map_), onto, vocab=vocab)


def _oracle_scores(m: SemanticMap, onto: Ontology, cid: int, name: str, kind: str, env_id) -> torch.Tensor:
    from keys_rl.world import WorldConfig, environment

    targets = [*onto.targets, *onto.unseen_targets]
    if name not in targets:
        raise KeysRLError(
            f"--policy {kind} reads the hidden spawn model P(target | furniture) of a generator environment, which "
            f"ontology {onto.name!r} defines only for its target classes ({', '.join(targets)}); {name!r} is not one "
            "of them, so there is no oracle answer. Fix: ask for one of those, or use a learned policy "
            "(--checkpoint), which reads any word with a vector."
        )
    if isinstance(env_id, bool) or not isinstance(env_id, int) or env_id < 0:
        raise KeysRLError(f"env id {env_id!r} is invalid: expected a non-negative integer (e.g. --env-id 0).")
    _, models = environment(env_id, WorldConfig(), onto)
    C = len(onto.classes)
    cls = m.landmark_class_ids
    p_lm = torch.where(cls < C, models[0, cid, cls.clamp_max(C - 1)], 0.0)  # extra classes: never a spawn site
    lm, pose = m.visibility
    p = p_lm[lm]
    if kind == "oracle":
        log_miss = torch.zeros(m.num_poses).index_add(0, pose, torch.log1p(-p))
        return -torch.expm1(log_miss)
    return torch.zeros(m.num_poses).scatter_reduce(0, pose, p, "amax")


def rank(map, target: str, policy, *, top: int | None = None, env_id: int = 0, ontology=None,
         vocab=None) -> list[dict]:
    """The poses of ``map`` ranked for ``target`` by ``policy``, best first.

    Args:
        map, target, policy, env_id, ontology, vocab: as for :func:`query`.
        top: keep the ``top`` best poses (default: all).

    Returns:
        ``[{"rank", "pose", "index", "probability", "room", "landmarks", ("logit")}, ...]``
        (:meth:`QueryResult.ranking`).

    Example:
        >>> r = rank("examples/apartment.json", "keys", "oracle", top=1)[0]
        >>> r["pose"], r["room"], [lm["class"] for lm in r["landmarks"]]
        ('p02', 'living room', ['sofa', 'armchair', 'dining-table'])
    """
    if top is not None and (isinstance(top, bool) or not isinstance(top, int) or top < 1):
        raise KeysRLError(f"top={top!r} is invalid: expected a positive integer (or None for every pose).")
    return query(map, target, policy, env_id=env_id, ontology=ontology, vocab=vocab).ranking(top)


# ------------------------------------------------------------------ plotting
def _serpentine(n: int) -> torch.Tensor:
    """Deterministic positions of ``n`` poses along a snake (rows of ``~sqrt(2n)``), in index order."""
    width = max(int(math.ceil(math.sqrt(2 * n))), 1)
    i = torch.arange(n)
    row, col = i // width, i % width
    col = torch.where(row % 2 == 1, width - 1 - col, col)
    return torch.stack([col.double(), -2.0 * row.double()], 1)


def _positions(m: SemanticMap, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, str]:
    """``(pose_xy [P, 2], landmark_xy [L, 2], how)``: the map's positions, else a layout."""
    P, L = m.num_poses, m.num_landmarks
    if m.pose_positions is not None and not torch.isnan(m.pose_positions).any():
        pose_xy, how = m.pose_positions[:, :2].double(), "positions"
    else:
        chain = m.edges.shape[1] == P - 1 and bool((m.edges.sort(0).values == torch.stack(
            [torch.arange(P - 1), torch.arange(1, P)])).all()) if P > 1 else True
        pose_xy, how = None, "serpentine layout (pose chain)"
        if not chain:
            try:
                import networkx as nx

                G = nx.Graph()
                G.add_nodes_from(range(P))
                G.add_edges_from(m.edges.t().tolist())
                pos = nx.spring_layout(G, seed=seed, iterations=200)
                import numpy as np

                pose_xy = torch.from_numpy(np.array([pos[i] for i in range(P)], dtype=np.float64)) * 10.0
                how = "networkx spring layout"
            except ImportError:
                how = "serpentine layout (networkx missing)"
        if pose_xy is None:
            pose_xy = _serpentine(P)
    lm_xy = torch.full((L, 2), math.nan, dtype=torch.float64)
    if m.landmark_positions is not None and how == "positions":
        lm_xy = m.landmark_positions[:, :2].double().clone()
    missing = torch.isnan(lm_xy).any(1)
    if missing.any():  # next to the poses that see it
        span = float((pose_xy.max(0).values - pose_xy.min(0).values).max()) or 1.0
        lm, pose = m.visibility
        total = torch.zeros(L, 2, dtype=torch.float64).index_add(0, lm, pose_xy[pose])
        count = torch.bincount(lm, minlength=L).double()[:, None]
        centre = torch.where(count > 0, total / count.clamp_min(1), pose_xy.mean(0))
        angle = torch.arange(L, dtype=torch.float64) * 2.399963  # golden angle: neighbours fan out
        offset = 0.04 * span * torch.stack([angle.cos(), angle.sin()], 1)
        lm_xy = torch.where(missing[:, None], centre + offset, lm_xy)
    return pose_xy, lm_xy, how


def plot_query(result: QueryResult, path, *, top: int = 10, label_landmarks: bool | None = None,
               seed: int = 0, dpi: int = 150) -> Path:
    """Draws the map with every pose coloured by its score and writes a PNG.

    Pose–pose edges are solid grey lines, visibility links thin dashed lines, landmarks
    orange squares labelled with their class, the ``top`` best poses ringed and numbered.
    Node positions come from the map when every pose has one (landmarks without a
    position sit next to the poses that see them); otherwise a chain of poses is drawn as
    a snake and any other graph with a seeded networkx spring layout. Uses matplotlib's
    Agg canvas directly (no global backend change).

    Args:
        result: a :class:`QueryResult` from :func:`query`.
        path: the PNG file to write.
        top: how many best poses to mark.
        label_landmarks: label every landmark (default: when there are at most 60;
            otherwise only those seen from the marked poses).
        seed: seed of the spring layout.
        dpi: resolution.

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    m = result.map
    pose_xy, lm_xy, how = _positions(m, seed)
    probs = result.probabilities.double()
    order = result.order()[:top].tolist()
    P, L = m.num_poses, m.num_landmarks
    big = P > 200
    fig = Figure(figsize=(11, 8) if not big else (14, 10), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    lm, vp = m.visibility
    if lm.numel():
        vis = torch.stack([lm_xy[lm], pose_xy[vp]], 1).numpy()
        ax.add_collection(LineCollection(vis, colors="#d9a05b", linewidths=0.6, linestyles=(0, (3, 3)), alpha=0.55,
                                         zorder=1))
    if m.edges.numel():
        seg = torch.stack([pose_xy[m.edges[0]], pose_xy[m.edges[1]]], 1).numpy()
        ax.add_collection(LineCollection(seg, colors="#8a8a8a", linewidths=1.0 if big else 1.6, zorder=2))
    if m.pose_rooms and any(r is not None for r in m.pose_rooms) and not big:
        for room in m.rooms:
            sel = torch.tensor([r == room for r in m.pose_rooms])
            cx, cy = pose_xy[sel].mean(0).tolist()
            ax.text(cx, cy, room, fontsize=15, color="#b0b0b0", ha="center", va="center", zorder=0,
                    fontweight="bold")
    # oracles: an absolute scale from 0. A learned policy's softmax is either near 1/P everywhere
    # (untrained) or peaked on a few poses: its colours span its own range, on a log scale when
    # that range covers more than a factor 20 (the colour bar gives the values)
    from matplotlib.colors import LogNorm, Normalize

    lo, hi = float(probs.min()), float(probs.max())
    label = {"learned": "P(first goal)", "oracle": f"P(pose sees {result.target})",
             "oracle_paper": "max landmark spawn probability", "random": "uniform"}[result.kind]
    if result.kind == "learned" and lo > 0 and hi / lo > 20:
        norm, label = LogNorm(vmin=lo, vmax=hi), label + ", log scale"
    elif result.kind == "learned":
        norm = Normalize(vmin=lo, vmax=hi if hi > lo else lo + (abs(lo) * 1e-3 or 1.0))
    else:
        norm = Normalize(vmin=0.0, vmax=hi if hi > 0 else 1.0)
    sc = ax.scatter(pose_xy[:, 0], pose_xy[:, 1], c=probs.numpy(), cmap="viridis", norm=norm,
                    s=18 if big else 110, edgecolors="#333333", linewidths=0.3 if big else 0.8, zorder=4)
    cbar = fig.colorbar(sc, ax=ax, fraction=0.035, pad=0.02)
    cbar.set_label(label)
    top_xy = pose_xy[order]
    ax.scatter(top_xy[:, 0], top_xy[:, 1], s=(140 if big else 330), facecolors="none", edgecolors="#d62728",
               linewidths=2.0, zorder=5)
    for r, i in enumerate(order, start=1):
        x, y = pose_xy[i].tolist()
        ax.annotate(f"{r}", (x, y), xytext=(8, 8), textcoords="offset points", fontsize=9, color="#d62728",
                    fontweight="bold", zorder=8, bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.8))
    if L:
        ax.scatter(lm_xy[:, 0], lm_xy[:, 1], marker="s", s=14 if big else 70, c="#f39c34", edgecolors="#7a4a10",
                   linewidths=0.6, zorder=3)
        if label_landmarks is None:
            label_landmarks = L <= 60
        labelled = range(L) if label_landmarks else sorted({j for j, i in m.visibility.t().tolist() if i in set(order)})
        for j in labelled:
            x, y = lm_xy[j].tolist()
            ax.annotate(m.landmark_classes[j], (x, y), xytext=(0, -11), textcoords="offset points", fontsize=8,
                        ha="center", va="top", color="#5a3408", zorder=6,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
    handles = [
        Line2D([], [], marker="o", ls="", mfc="#3b8bc2", mec="#333333", label="pose (colour: score)"),
        Line2D([], [], marker="s", ls="", mfc="#f39c34", mec="#7a4a10", label="landmark (class)"),
        Line2D([], [], marker="o", ls="", mfc="none", mec="#d62728", mew=2, ms=11, label=f"top {len(order)} poses"),
        Line2D([], [], color="#8a8a8a", lw=1.6, label="pose–pose edge"),
        Line2D([], [], color="#d9a05b", lw=0.8, ls=(0, (3, 3)), label="visibility"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
    ax.set_aspect("equal" if how == "positions" else "auto", adjustable="datalim")
    ax.autoscale_view()
    ax.margins(0.06)
    if how != "positions":
        ax.set_xticks([])
        ax.set_yticks([])
    elif m.meta.get("units"):
        ax.set_xlabel(f"x [{m.meta['units']}]")
        ax.set_ylabel(f"y [{m.meta['units']}]")
    name = m.name or Path(str(m.source)).name
    status = f" ({result.target_status})" if result.target_status else ""
    ax.set_title(f"Where to look for: {result.target}{status}   policy: {result.policy}\n"
                 f"map: {name}, {P} poses, {L} landmarks; drawn with {how}", fontsize=11)
    fig.tight_layout(rect=(0, 0.035, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


# ----------------------------------------------------------------------- CLI
def _landmark_text(lms: list[dict]) -> str:
    parts = [str(l["class"]) if str(l["id"]) == str(l["class"]) else f"{l['id']} ({l['class']})" for l in lms]
    return ", ".join(parts) or "-"


def format_ranking(result: QueryResult, rows: list[dict]) -> str:
    """The CLI's table: a header paragraph, then one line per pose."""
    m = result.map
    status = f" ({result.target_status})" if result.target_status else ""
    head = [f"Where to look for: {result.target}{status}; map {m.name or m.source!r}: {m.num_poses} poses, "
            f"{m.num_landmarks} landmarks",
            f"policy {result.policy}: {result.meaning}"]
    pw = max([4, *(len(str(r["pose"])) for r in rows)])
    rw = max([4, *(len(str(r["room"] or "-")) for r in rows)])
    lines = [f"{'rank':>4}  {'pose':<{pw}}  {'probability':>11}  {'room':<{rw}}  landmarks seen"]
    for r in rows:
        lines.append(f"{r['rank']:>4}  {str(r['pose']):<{pw}}  {r['probability']:>11.4f}  "
                     f"{str(r['room'] or '-'):<{rw}}  {_landmark_text(r['landmarks'])}")
    return "\n".join(head + lines)


def main(argv=None) -> int:
    """``python -m keys_rl.query --map FILE --target WORD (--checkpoint FILE | --policy NAME) ...``."""
    from keys_rl.cli import run_cli

    parser = argparse.ArgumentParser(
        prog="python -m keys_rl.query",
        description="Rank the pose nodes of a keys_rl.map file by where a policy would look for a target object.",
    )
    parser.add_argument("--map", required=True, help="a keys_rl.map JSON file (docs/map_format.md)")
    parser.add_argument("--target", required=True, help="the object to find, any word the policy's vocabulary has")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="a policy checkpoint (policy.pt of python -m keys_rl.train)")
    who.add_argument("--policy", choices=list(BASELINES), help="a baseline instead of a learned policy")
    parser.add_argument("--top", type=int, default=10, help="how many poses to list (default 10; 0: all)")
    parser.add_argument("--plot", metavar="PNG", help="also draw the map, poses coloured by probability")
    parser.add_argument("--env-id", type=int, default=0,
                        help="environment id whose hidden spawn model the oracles read (default 0)")
    parser.add_argument("--ontology", default=None, help="ontology name or file (default: the checkpoint's, or paper)")
    parser.add_argument("--json", action="store_true", help="print the ranking as JSON")
    args = parser.parse_args(argv)
    if args.top < 0:
        parser.error(f"argument --top: expected a number >= 0, got {args.top}")

    @run_cli
    def body():
        result = query(args.map, args.target, args.checkpoint or args.policy, env_id=args.env_id,
                       ontology=args.ontology)
        rows = result.ranking(args.top or None)
        if args.json:
            print(json.dumps({"map": str(args.map), "target": result.target, "target_status": result.target_status,
                              "policy": result.policy, "meaning": result.meaning, "poses": rows}, indent=2))
        else:
            print(format_ranking(result, rows))
        if args.plot:
            out = plot_query(result, args.plot, top=args.top or 10)
            print(f"plot: {out}", file=sys.stderr if args.json else sys.stdout)
        return 0

    return body()


if __name__ == "__main__":
    raise SystemExit(main())
