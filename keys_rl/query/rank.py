r"""Ask a policy "where are the keys?" on a map file: ranked poses, and a picture.

A query takes a map (:mod:`keys_rl.world.maps`), a target word and a policy, and scores
every pose node of the map:

* a **learned policy** (a checkpoint of :mod:`keys_rl.store.checkpoint`, or an actor): the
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
(``wallet``), or a word that is no class at all (``passport``), and on a map of another
ontology (``--ontology mine.yaml``). The map's class table is extended with the word
(:meth:`SemanticMap.with_classes <keys_rl.world.maps.SemanticMap.with_classes>`) and the
network's frozen class table is rebuilt for it by class name, as evaluation does
(:func:`keys_rl.store.checkpoint.match_policy_classes`): known classes keep their stored vectors,
new ones come from the checkpoint's own vocabulary config (``payload["vocab"]``: source,
file, preprocessing), checked to reproduce the stored rows. A word without a vector is an
error that names the closest known words. The oracles need the hidden spawn model, which
exists only for the ontology's target classes.

Command line::

    python -m keys_rl.query --map examples/apartment.json --target keys --policy oracle
    python -m keys_rl.query --map examples/apartment.json --target wallet \
        --checkpoint outputs/train/<date>/<time>/policy.pt --top 5 --plot wallet.png

The table lists rank, pose id (from the file), score, room and the landmarks the pose
sees; ``--json`` prints the same as JSON; ``--plot FILE`` also draws the map
(:mod:`keys_rl.query.plot`; the file is checked before the query runs). User errors end
with one paragraph on stderr and exit status 2.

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
import difflib
import json
import sys
from pathlib import Path

import torch

from keys_rl import keys as K
from keys_rl.baselines import BASELINES
from keys_rl.store.checkpoint import load_policy, match_policy_classes
from keys_rl.cli import run_cli
from keys_rl.errors import KeysRLError, check_int
from keys_rl.nn import policy_net
from keys_rl.query.plot import format_ranking, plot_file, plot_query
from keys_rl.query.result import QueryResult
from keys_rl.world import (Ontology, SemanticMap, as_ontology, format_plausibility, load_map, map_oracle_scores,
                           plausibility)

__all__ = ["DEFAULT_CHECKPOINT", "QueryResult", "format_ranking", "main", "plausibility_of", "query", "rank"]

#: the policy a query uses when none is named: the shipped generalist (docs/real_maps_slam.md)
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "data" / "generalist.pt"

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


def _learned(policy, ontology):
    """``(actor, description, ontology)`` for a learned policy (a checkpoint: its own ontology unless one is given)."""
    if isinstance(policy, (str, Path)):
        path = Path(policy).expanduser()
        actor = load_policy(path)  # the file read once: its metadata (actor.checkpoint) names the ontology
        onto = as_ontology(ontology) if ontology is not None else _payload_ontology(actor.checkpoint, path)
        return actor, str(policy), onto
    try:
        policy_net(policy)
    except (TypeError, AttributeError):
        raise KeysRLError(
            f"policy {type(policy).__name__} is neither a baseline name ({', '.join(BASELINES)}), a checkpoint "
            "path, nor an actor holding a keys_rl policy network (GCNPolicyNet or PyGPolicyNet)."
        ) from None
    return policy, type(policy).__name__, as_ontology(ontology)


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
            of a policy checkpoint, or an actor / network (:class:`~keys_rl.nn.GCNPolicyNet`, :class:`~keys_rl.nn.PyGPolicyNet`).
        env_id: environment id of the hidden spawn model (oracles only).
        ontology: the ontology of the map (default: the checkpoint's; ``"paper"`` otherwise); another
            one than the checkpoint's is matched by class name (module docstring).
        vocab: vocabulary config for an actor without checkpoint metadata (default: bundled); for a
            checkpoint, fields that replace its stored ones, e.g. ``{"path": FILE}`` when its vector
            file moved (only classes new to the policy need the file).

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
        actor, description, onto = _learned(policy, ontology)
    else:
        actor, description, onto = None, kind, as_ontology(ontology)
    smap = _load(map, onto, False)  # (the vectors of classes new to a policy are checked when its table grows)
    extended = smap.with_classes([target])
    cid = extended.class_id(target)
    name = extended.classes[cid]
    status = _target_status(onto, name, cid)
    P = smap.num_poses
    logits = None
    if kind == "learned":
        net = policy_net(match_policy_classes(actor, extended.classes, vocab))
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
        probs = map_oracle_scores(extended, onto, cid, name, kind, env_id)
    return QueryResult(extended, name, cid, kind, description, probs, logits,
                       env_id if kind in ("oracle", "oracle_paper") else None, status)


def _load(map_, onto: Ontology, vocab) -> SemanticMap:
    if isinstance(map_, SemanticMap):
        if list(map_.classes[:len(onto.classes)]) != list(onto.classes):
            raise KeysRLError(f"map {map_.source!r} was loaded with another ontology than the policy's "
                              f"({onto.name!r}). Fix: load_map(path, ontology) with the policy's ontology.")
        return map_
    return load_map(str(map_), onto, vocab=vocab)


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
    if top is not None:
        check_int(top, "top", expected="a positive integer (or None for every pose)")
    return query(map, target, policy, env_id=env_id, ontology=ontology, vocab=vocab).ranking(top)


def plausibility_of(map, policy=DEFAULT_CHECKPOINT, *, env_id: int = 0, ontology=None, vocab=None) -> dict:
    """:func:`keys_rl.world.plausibility` of ``policy``'s :func:`query` rankings for every target of its ontology.

    Example:
        >>> plausibility_of("examples/apartment.json", "oracle")["rates"]["training"]
        {'targets': 20, 'top1': 1.0, 'top3': 1.0}
    """
    onto = as_ontology(ontology)
    if isinstance(policy, (str, Path)) and policy not in BASELINES:
        actor, _, onto = _learned(policy, ontology)
        policy = match_policy_classes(actor, onto.classes, vocab)
    smap = _load(map, onto, False)
    return plausibility(smap, onto, lambda t: query(smap, t, policy, env_id=env_id, ontology=onto, vocab=vocab).order())


# ----------------------------------------------------------------------- CLI
def main(argv=None) -> int:
    """``python -m keys_rl.query --map FILE --target WORD (--checkpoint FILE | --policy NAME) ...``."""
    parser = argparse.ArgumentParser(
        prog="python -m keys_rl.query",
        description="Rank the pose nodes of a keys_rl.map file by where a policy would look for a target object.",
    )
    parser.add_argument("--map", required=True, help="a keys_rl.map JSON file (docs/map_format.md)")
    parser.add_argument("--target", help="the object to find, any word the policy's vocabulary has")
    parser.add_argument("--all-targets", action="store_true", help="instead: top-1/3 plausibility for every target")
    who = parser.add_mutually_exclusive_group()
    who.add_argument("--checkpoint", help="a policy.pt of python -m keys_rl.train (default: the shipped generalist)")
    who.add_argument("--policy", choices=list(BASELINES), help="a baseline instead of a learned policy")
    parser.add_argument("--top", type=int, default=10, help="how many poses to list (default 10; 0: all)")
    parser.add_argument("--plot", metavar="FILE", help="also draw the map, poses coloured by probability: a PNG "
                        "(.pdf or .svg by extension; a name without extension gets .png)")
    parser.add_argument("--env-id", type=int, default=0,
                        help="environment id whose hidden spawn model the oracles read (default 0)")
    parser.add_argument("--ontology", default=None, help="ontology name or file (default: the checkpoint's, or paper)")
    parser.add_argument("--vectors", metavar="FILE", default=None,
                        help="the word-vector file the checkpoint was trained with, if it moved (default: the path "
                             "stored in the checkpoint; only words new to the policy need it)")
    parser.add_argument("--json", action="store_true", help="print the ranking as JSON")
    args = parser.parse_args(argv)
    if args.top < 0 or (args.target is None) != args.all_targets:
        parser.error(f"argument --top: expected a number >= 0, got {args.top}" if args.top < 0 else
                     "give either --target WORD or --all-targets")

    @run_cli
    def body():
        plot = plot_file(args.plot) if args.plot else None  # a bad plot path fails before any work
        policy = args.checkpoint or args.policy or DEFAULT_CHECKPOINT
        vocab = {"path": args.vectors} if args.vectors else None
        if args.all_targets:
            report = plausibility_of(args.map, policy, env_id=args.env_id, ontology=args.ontology, vocab=vocab)
            print(json.dumps(report, indent=2) if args.json else format_plausibility(report, f"{args.map}: {policy}"))
            return 0
        result = query(args.map, args.target, policy, env_id=args.env_id, ontology=args.ontology, vocab=vocab)
        rows = result.ranking(args.top or None)
        if args.json:
            print(json.dumps({"map": str(args.map), "target": result.target, "target_status": result.target_status,
                              "policy": result.policy, "meaning": result.meaning, "poses": rows}, indent=2))
        else:
            print(format_ranking(result, rows))
        if plot is not None:
            print(f"plot: {plot_query(result, plot, top=args.top or 10)}", file=sys.stderr if args.json else sys.stdout)
        return 0

    return body()

