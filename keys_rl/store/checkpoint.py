"""Policy checkpoints: the network's weights plus everything needed to rebuild and check it.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values (so
it loads with ``torch.load(weights_only=True)``, never unpickling code)::

    {
      "format": "keys_rl.policy", "version": 1,
      "state_dict": {...},                 # the network's weights, incl. the class-vector buffer
      "model": {"name": "gcn", "gcn_channels": [64], "mlp_channels": [64, 32], "target_bias": False,
                "target_blind": False},  # the fields of conf/model/<name>.yaml (model=pyg: conv, layers, ...)
      "vocab": {"source": "bundled", "path": None, "preprocess": "center"},
      "ontology": {"name": "paper", "classes": ["<pose>", "kitchen-table", ...]},
      "config": {...},                     # the run's resolved config (or None)
      "extra": {...},                      # anything else the writer adds (episodes trained, ...)
    }

The word vectors travel inside the weights (``class_vectors`` buffer), so loading needs
neither the vector files nor network access. To evaluate or query a policy on other classes
(a user's ontology with new unseen targets or furniture, a map's extra landmarks, any word),
:func:`match_policy_classes` rebuilds its class table by class name: known classes keep their
stored vectors, new ones come from the checkpoint's own vocabulary config, which must reproduce
the stored rows. Training-time loading (:func:`load_weights`, resume) refuses a checkpoint whose
architecture, word vectors or ontology classes differ from what the caller expects, with
a :class:`CheckpointMismatchError` naming the field, both values and a fix.

Example:
    >>> import tempfile, os
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.nn import build_actor
    >>> from keys_rl.world import Ontology
    >>> onto, model = Ontology.load("paper"), {"gcn_channels": [64], "mlp_channels": [64, 32]}
    >>> actor = build_actor(model, None, onto)
    >>> path = os.path.join(tempfile.mkdtemp(), "policy.pt")
    >>> save_checkpoint(path, actor, model_cfg=model, vocab_cfg=None, ontology=onto).name
    'policy.pt'
    >>> load_policy(path, ontology=onto)(SemanticMapEnv(batch_size=2).reset())["action"].shape
    torch.Size([2])
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from keys_rl.store.atomic import atomic_torch_save
from keys_rl.compute import Compute
from keys_rl.conf import group_defaults
from keys_rl.errors import KeysRLError
from keys_rl.store.jsonio import plain
from keys_rl.nn import MODELS, POLICY_NETS, build_net, make_actor, policy_net
from keys_rl.world import VOCAB_DEFAULTS, VectorFileNotFoundError, match_class_vectors

__all__ = [
    "CheckpointMismatchError",
    "check_compatible",
    "load_checkpoint",
    "load_policy",
    "load_weights",
    "match_policy_classes",
    "save_checkpoint",
]

FORMAT, VERSION = "keys_rl.policy", 1
_VOCAB_FIELDS = ("source", "path", "preprocess")
_VOCAB_CHECKED = ("source", "preprocess")  # the file path may differ between machines; the table is compared instead


class CheckpointMismatchError(KeysRLError, ValueError):
    """A checkpoint does not fit: its architecture, vectors or ontology differ from the expected ones."""


#: ``model`` settings removed in issue #31 (measured not to pay, docs/results.md), each with the value whose network
#: keys_rl no longer builds: a checkpoint recorded with it is refused; any other recorded value (e.g. an old
#: ``history_gate: false``) is the network of today and loads
REMOVED_SETTINGS = {"history_gate": True, "similarity": "cosine"}


def model_spec(model_cfg) -> dict:
    """The architecture fields of a ``model`` config: those of ``conf/model/<name>.yaml``, its defaults filled in
    (how the network computes is the run's ``compute``, never part of a checkpoint).

    ``name`` defaults to ``gcn`` (checkpoints written before it was stored); a name that no
    ``conf/model`` file has keeps only itself.
    """
    cfg = plain(model_cfg or {})
    name = cfg.get("name", "gcn")
    fields = group_defaults("model", name) if name in MODELS else {"name": name}
    return {k: cfg.get(k, v) for k, v in fields.items()}


def vocab_spec(vocab_cfg) -> dict:
    """The vector-source fields of a ``vocab`` config (``None`` = the bundled table)."""
    if isinstance(vocab_cfg, str):
        vocab_cfg = {"source": vocab_cfg}
    cfg = {**VOCAB_DEFAULTS, **plain(vocab_cfg or {})}
    return {k: cfg[k] for k in _VOCAB_FIELDS}


def save_checkpoint(path, actor: nn.Module, *, model_cfg, vocab_cfg, ontology, config=None, extra=None) -> Path:
    """Writes the policy network of ``actor`` with its architecture, vector source and ontology.

    Args:
        path: destination file (parent folders are created).
        actor: an actor from :func:`keys_rl.nn.make_actor`, or the network itself (one of
            :data:`keys_rl.nn.POLICY_NETS`).
        model_cfg, vocab_cfg: the ``model`` and ``vocab`` config nodes it was built from.
        ontology: the :class:`~keys_rl.world.Ontology` whose class ids it reads.
        config: the run's whole config (stored resolved, for reference).
        extra: more plain values to store (e.g. ``{"episodes": 50000}``).

    Returns:
        The path written.
    """
    net = policy_net(actor)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "model": model_spec(model_cfg),
        "vocab": vocab_spec(vocab_cfg),
        "ontology": {"name": ontology.name, "classes": list(ontology.classes)},
        "config": plain(config),
        "extra": plain(extra or {}),
    }
    return atomic_torch_save(payload, path)


def load_checkpoint(path, map_location="cpu") -> dict:
    """Reads a checkpoint file safely (``weights_only=True``) and checks its format.

    Raises:
        KeysRLError: the file is missing, not a torch file, not a keys_rl policy checkpoint, or its
            weights are not all finite.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise KeysRLError(f"checkpoint {str(path)!r} does not exist. Fix: pass the policy.pt of a training run "
                          "(outputs/train/<date>/<time>/policy.pt).")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling failure is a bad file for the user
        raise KeysRLError(f"checkpoint {str(path)!r} could not be read as a weights-only torch file ({err}). "
                          "Fix: pass a policy.pt written by keys_rl.train (or keys_rl.store.checkpoint.save_checkpoint).") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise KeysRLError(f"{str(path)!r} is not a keys_rl policy checkpoint (format {found!r}, expected {FORMAT!r}). "
                          "Fix: pass a policy.pt written by keys_rl.train.")
    if payload.get("version", 0) > VERSION:
        raise KeysRLError(f"checkpoint {str(path)!r} has format version {payload['version']}, newer than this "
                          f"keys_rl reads ({VERSION}). Fix: upgrade keys_rl.")
    _check_removed_settings(payload.get("model") or {}, path)
    _check_finite(payload.get("state_dict"), path)
    return payload


def _check_removed_settings(spec: dict, path) -> None:
    """Refuses a checkpoint whose network used a setting of :data:`REMOVED_SETTINGS` (it would load as another one)."""
    for key, value in REMOVED_SETTINGS.items():
        if isinstance(spec, dict) and spec.get(key) == value:
            raise CheckpointMismatchError(
                f"checkpoint {str(path)!r} holds a network trained with model.{key}={value}, an option removed from "
                "keys_rl (issue #31: it did not pay, docs/results.md), so this keys_rl cannot rebuild it. Fix: train "
                f"a new one, or load it with a keys_rl from before the removal (git log -S {key}).")



def _check_finite(state, path) -> None:
    """Refuses a state dict with NaN or infinite weights (a diverged run): it would score every pose NaN."""
    bad = {k: int((~torch.isfinite(v)).sum()) for k, v in (state or {}).items()
           if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())}
    if bad:
        first = next(iter(bad))
        raise KeysRLError(f"checkpoint {str(path)!r} has non-finite weights (NaN or infinity) in {len(bad)} of its "
                          f"tensors, e.g. {bad[first]} entries of {first!r}: the run that wrote it diverged. Fix: use "
                          "an earlier checkpoint, or retrain (e.g. with a smaller train.lr or train.max_grad_norm=1).")


def _mismatch(path, what: str, found, expected, fix: str) -> CheckpointMismatchError:
    return CheckpointMismatchError(
        f"checkpoint {str(path)!r} does not match: {what} is {found!r} in the checkpoint but {expected!r} here. Fix: {fix}"
    )


def check_compatible(payload: dict, *, model_cfg=None, vocab_cfg=None, ontology=None, class_vectors=None,
                     path="<checkpoint>") -> None:
    """Raises :class:`CheckpointMismatchError` if the checkpoint differs from what is expected.

    Every argument left ``None`` is not checked.

    Args:
        payload: a dict from :func:`load_checkpoint`.
        model_cfg: expected architecture (``model`` config): every field of its ``conf/model`` file.
        vocab_cfg: expected vector source and preprocessing (``vocab`` config).
        ontology: expected ontology; its class list (names and order) must be identical.
        class_vectors: expected ``[C, d]`` class table; must equal the stored one.
    """
    if model_cfg is not None:
        want, have = model_spec(model_cfg), model_spec(payload["model"])  # fields older files lack: defaults
        for key in want:  # "name" first: the other fields belong to it
            if have.get(key) != want[key]:
                raise _mismatch(path, f"the architecture field model.{key}", have.get(key), want[key],
                                f"set model.{key}={have.get(key)} to use this checkpoint, or train a new one.")
    if vocab_cfg is not None:
        want, have = vocab_spec(vocab_cfg), payload["vocab"]
        for key in _VOCAB_CHECKED:
            if have.get(key) != want[key]:
                raise _mismatch(path, f"the word-vector setting vocab.{key}", have.get(key), want[key],
                                f"set vocab.{key}={have.get(key)} (the vectors it was trained with), or train a new one.")
    if ontology is not None:
        have, want = list(payload["ontology"]["classes"]), list(ontology.classes)
        if have != want:
            diff = next((i for i, (a, b) in enumerate(zip(have, want)) if a != b), min(len(have), len(want)))
            raise _mismatch(
                path, f"the ontology's class list (first difference at class id {diff}; "
                f"{len(have)} vs {len(want)} classes)",
                have[diff] if diff < len(have) else "<end>", want[diff] if diff < len(want) else "<end>",
                f"use the ontology it was trained with (env.ontology={payload['ontology']['name']}).")
    if class_vectors is not None:
        stored = payload["state_dict"]["class_vectors"]
        if stored.shape != class_vectors.shape or not torch.equal(stored, class_vectors.detach().cpu().to(stored.dtype)):
            raise _mismatch(path, "the class word-vector table", f"{tuple(stored.shape)} table from {payload['vocab']}",
                            f"{tuple(class_vectors.shape)} table", "use the vocab config the checkpoint was trained with.")


def _net_from_payload(payload: dict, path, compute: Compute | None = None) -> nn.Module:
    state = payload["state_dict"]
    spec = payload["model"]
    if spec.get("name", "gcn") not in MODELS:
        raise _mismatch(path, "model.name", spec.get("name"), " or ".join(MODELS),
                        "a newer keys_rl wrote it; upgrade keys_rl.")
    net = build_net(spec, state["class_vectors"], compute)
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [k for k in expected if k in state and expected[k].shape != state[k].shape]
    if missing or unexpected or shapes:
        raise CheckpointMismatchError(
            f"checkpoint {str(path)!r} is inconsistent with its own architecture {spec}: missing weights {missing}, "
            f"unexpected weights {unexpected}, wrong shapes {shapes}. Fix: re-export it with keys_rl.store.checkpoint.save_checkpoint."
        )
    net.load_state_dict(state)
    return net


def load_policy(path, device="cpu", *, model_cfg=None, vocab_cfg=None, ontology=None, compute: Compute | None = None):
    """Rebuilds the trained actor of a checkpoint, ready to act on env observations.

    Args:
        path: the checkpoint file.
        device: where to put the actor.
        model_cfg, vocab_cfg, ontology: if given, the checkpoint must match them
            (see :func:`check_compatible`).
        compute: the form of the rebuilt network and sampler (:func:`keys_rl.nn.build_net`; default ``fastest``).

    Returns:
        A :func:`~keys_rl.nn.make_actor` actor in eval mode that samples goals (use
        ``set_exploration_type(ExplorationType.DETERMINISTIC)`` for the mode). Its
        ``checkpoint`` attribute holds the stored metadata (without the weights), ``class_names``
        the names of its class-table rows (for :func:`match_policy_classes`).
    """
    payload = load_checkpoint(path)
    check_compatible(payload, model_cfg=model_cfg, vocab_cfg=vocab_cfg, ontology=ontology, path=path)
    compute = Compute() if compute is None else compute
    actor = make_actor(_net_from_payload(payload, path, compute), sampler=compute.sampler).to(device).eval()
    actor.checkpoint = {k: v for k, v in payload.items() if k != "state_dict"}
    actor.class_names = tuple(payload["ontology"]["classes"])
    return actor


def load_weights(actor: nn.Module, path, *, model_cfg=None, vocab_cfg=None, ontology=None) -> dict:
    """Initialises ``actor``'s network from a checkpoint (e.g. a pre-trained one), after checking it fits.

    The stored class-vector table must equal the network's own (same vectors, same
    preprocessing, same ontology), and the architecture must match.

    Returns:
        The checkpoint's metadata (without the weights).
    """
    net = policy_net(actor)
    payload = load_checkpoint(path)
    check_compatible(payload, model_cfg=model_cfg, vocab_cfg=vocab_cfg, ontology=ontology,
                     class_vectors=net.class_vectors, path=path)
    src = _net_from_payload(payload, path)
    if [tuple(p.shape) for p in src.parameters()] != [tuple(p.shape) for p in net.parameters()]:
        raise _mismatch(path, "the architecture", payload["model"], f"{type(net).__name__} with other parameter shapes",
                        "use a model config with the checkpoint's layer sizes.")
    net.load_state_dict(src.state_dict())
    return {k: v for k, v in payload.items() if k != "state_dict"}


def match_policy_classes(policy, classes: Sequence[str], vocab=None):
    """``policy`` with its frozen class table rebuilt for ``classes`` by class name (evaluation, queries).

    Classes the policy knows keep their stored vectors bit for bit (in ``classes``' order, so a
    reordered ontology scores a same-named class the same); new classes (unseen targets, furniture,
    a map's extra landmarks, a query word) get vectors from the checkpoint's own vocabulary
    (:func:`~keys_rl.world.match_class_vectors`). Training-time loads (:func:`load_weights`, resume)
    stay strict: they never call this.

    Args:
        policy: an actor holding one of :data:`~keys_rl.nn.POLICY_NETS` (e.g. from :func:`load_policy`,
            whose ``class_names`` attribute names its rows); anything else is returned as is. An actor
            without ``class_names`` is taken to have the first ``C`` names of ``classes``.
        classes: the class list of the ontology (or map) the policy will read.
        vocab: fields replacing the checkpoint's stored ``vocab`` config, e.g. ``{"path": FILE}`` when its
            vector file moved (for an actor without one: its vocab config; a bare string is a source name).

    Returns:
        ``policy`` itself if nothing changes, else a copy whose ``class_names`` are ``classes`` and whose
        ``new_classes`` attribute names the classes new to the checkpoint.

    Raises:
        KeysRLError: a new class has no word vector (named, with the closest known words), or its
            vocabulary's vector file is missing or gives other vectors for the stored classes.

    Example:
        >>> from keys_rl.nn import build_actor
        >>> from keys_rl.world import Ontology
        >>> onto = Ontology.load("paper")
        >>> actor = build_actor({}, None, onto)
        >>> mine = [*onto.classes, "passport"]
        >>> match_policy_classes(actor, mine).new_classes
        ('passport',)
    """
    nets = [m for m in policy.modules() if isinstance(m, POLICY_NETS)] if isinstance(policy, nn.Module) else []
    if not nets:
        return policy
    classes = list(classes)
    known = list(getattr(policy, "class_names", None) or classes[:nets[0].num_classes])
    if known == classes:
        return policy
    meta = getattr(policy, "checkpoint", None) or {}
    override = {"source": vocab} if isinstance(vocab, str) else plain(vocab or {})
    spec = vocab_spec({**(meta.get("vocab") or {}), **override})
    try:
        table, _ = match_class_vectors(nets[0].class_vectors, known, classes, spec)
    except VectorFileNotFoundError:
        raise KeysRLError(
            f"the classes {[c for c in classes if c not in known]} are new to the policy (its own classes' vectors "
            "travel in the checkpoint), so their vectors must come from the vector file it was trained with, "
            f"{spec['path']!r}, which does not exist here. Fix: pass that file (keys_rl.evaluate eval.vectors=FILE, "
            "keys_rl.query --vectors FILE), or use only classes the policy knows."
        ) from None
    earlier = getattr(policy, "new_classes", ())  # a policy matched before: its checkpoint's classes are known - earlier
    original = (meta.get("ontology") or {}).get("classes") or [c for c in known if c not in earlier]
    out = copy.deepcopy(policy)
    for net in out.modules():
        if isinstance(net, POLICY_NETS):
            net.class_vectors = table.to(net.class_vectors.device)
    out.class_names, out.new_classes = tuple(classes), tuple(c for c in classes if c not in set(original))
    return out
