"""The policy as a TorchRL actor: the network's logits, a masked categorical over the nodes, a sampled goal.

:func:`make_actor` wraps any logits network; :func:`build_net` and :func:`build_actor`
build the paper's network from a run's config; :func:`policy_net` finds the network
inside an actor.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence

from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, TensorDictSequential
from torch import Tensor, nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from keys_rl import keys as K
from keys_rl.compute import Compute
from keys_rl.envs import MapBank
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.nn.distributions import InverseCDFMaskedCategorical
from keys_rl.nn.fast_gcn import FastGCNPolicyNet
from keys_rl.nn.gcn import GCNPolicyNet
from keys_rl.nn.pyg import PyGPolicyNet
from keys_rl.world import class_vectors

__all__ = ["FINITE_NEG_INF", "MODELS", "POLICY_IN_KEYS", "POLICY_NETS", "SAMPLERS", "MapReader", "build_actor",
           "build_net", "make_actor", "policy_in_keys", "policy_net", "reads_history"]

#: the keys every policy network reads, in the order of :meth:`GCNPolicyNet.forward`: the observations and ``done``
#: (not an observation, only which rows to skip: see :func:`make_actor`)
POLICY_IN_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK, K.DONE)


#: a finite log-probability for the masked-out nodes (``make_actor(net, neg_inf=FINITE_NEG_INF)``): their
#: probabilities stay exactly 0, and ``prob * log_prob`` is 0 there instead of NaN (TorchRL's ``DiscreteSACLoss``)
FINITE_NEG_INF = -1e9


class MapReader(TensorDictModule):
    """TorchRL's ``TensorDictModule`` that names :class:`~keys_rl.envs.MapBank` when it meets a compact observation.

    A compact observation (``SemanticMapEnv(compact=True)``) holds a ``map_id`` instead of the map entries;
    given one without them, this raises a :class:`~keys_rl.errors.KeysRLError` saying to put
    ``MapBank(env.map_bank)`` first, instead of TorchRL's generic error on missing inputs. Otherwise it is a
    ``TensorDictModule`` (same parameters, same ``state_dict``).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = MapReader(torch.nn.Identity(), in_keys=[K.NODE_CLASS], out_keys=["out"])
        >>> m(TensorDict({K.MAP_ID: torch.zeros(2, dtype=torch.long)}, [2]))
        Traceback (most recent call last):
        ...
        keys_rl.errors.KeysRLError: a compact observation (map_id, no node_class) reached a network ... MapBank...
    """

    def forward(self, tensordict: TensorDictBase = None, *args, **kwargs):
        if isinstance(tensordict, TensorDictBase):
            _check_maps(tensordict, self.in_keys)
        return super().forward(tensordict, *args, **kwargs)


def _check_maps(tensordict: TensorDictBase, in_keys) -> None:
    """Raises the error of :class:`MapReader` when ``tensordict`` is compact and lacks a map entry of ``in_keys``."""
    wanted = [k for k in in_keys if k in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK)]
    if not wanted or wanted[0] in tensordict.keys() or K.MAP_ID not in tensordict.keys():
        return
    raise KeysRLError(f"a compact observation ({K.MAP_ID}, no {wanted[0]}) reached a network that reads the map: put "
                      "MapBank(env.map_bank) before it (keys_rl.envs.MapBank; TensorDictSequential(MapBank(bank), "
                      "actor)), or apply it to the replay-buffer sample")


def policy_in_keys(net: nn.Module) -> tuple:
    """The keys ``net`` reads: :data:`POLICY_IN_KEYS`, then ``map_id`` (which rows share a map) for a network whose
    ``forward`` takes it (keys_rl's; a network of yours with the six inputs gets those), then ``history`` for a
    network built with ``history=True``.

    Example:
        >>> import torch
        >>> policy_in_keys(GCNPolicyNet(torch.zeros(3, 4)))[-1]
        'map_id'
        >>> policy_in_keys(nn.Linear(2, 2)) == POLICY_IN_KEYS
        True
    """
    takes_id = any(p.name == "map_id" or p.kind is p.VAR_POSITIONAL
                   for p in inspect.signature(net.forward).parameters.values())
    keys = (*POLICY_IN_KEYS, K.MAP_ID) if takes_id else POLICY_IN_KEYS
    return (*keys, K.HISTORY) if reads_history(net) else keys


def reads_history(module: nn.Module) -> bool:
    """Whether a network or actor reads the ``history`` features (a network inside built with ``history=True``)."""
    return any(getattr(m, "history", False) is True for m in module.modules())


def make_actor(net: nn.Module, *, in_keys: Sequence | None = None, mask_key=K.ACTION_MASK,
               uniform: Callable | None = None, sampler: str = "inverse_cdf", neg_inf: float | None = None,
               map_bank: TensorDictBase | None = None) -> ProbabilisticActor:
    """Wraps a logits network as a TorchRL actor that samples allowed nodes.

    The network becomes ``MapReader(net, in_keys, out_keys=["logits"])`` (a ``TensorDictModule``); the
    actor draws ``action`` from ``MaskedCategorical(logits, mask=td[mask_key])`` (sampled by
    :class:`InverseCDFMaskedCategorical`) and
    writes its log-probability to ``action_log_prob``. It samples by default (the paper
    samples goals from the policy, also at evaluation); under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` it takes the mode.

    The default ``in_keys`` (:data:`POLICY_IN_KEYS`) end with the root ``done``. It is no
    observation: a row that is done has ended its episode and waits for the other rows of
    its batch (a wave of :func:`keys_rl.envs.rollout.rollout_episodes`, or ``env.rollout(...,
    break_when_all_done=True)``); its action is never used, since the env does not step it.
    :class:`~keys_rl.nn.FastGCNPolicyNet` skips such rows (logits 0), so a wave's last steps
    cost only the rows still playing; on every row that is not done the logits are the same
    with or without it. Neither TorchRL's ``is_init`` (an episode's *first* step) nor the
    env's ``goal_count`` (an episode that succeeds ends below the budget) tells that a row
    has ended. A TorchRL collector resets a done row before the policy sees it, so there
    ``done`` is False on every row and nothing is skipped.

    Args:
        net: a module mapping ``in_keys`` (positionally) to logits ``[*, N]``.
        in_keys: keys read by ``net`` (a missing one is passed as None; default :func:`policy_in_keys`).
        mask_key: the boolean key of allowed actions.
        uniform: the sampler's source of uniform numbers (default: the global torch RNG;
            see :class:`InverseCDFMaskedCategorical`).
        sampler: ``"inverse_cdf"`` (:class:`InverseCDFMaskedCategorical`, the fast modes) or ``"torchrl"``
            (TorchRL's ``MaskedCategorical`` as it is, ``compute=reference``; ``uniform`` must then be None):
            :attr:`keys_rl.compute.Compute.sampler`.
        neg_inf: the log-probability of masked-out nodes (default ``-inf``, TorchRL's): a finite one
            (:data:`FINITE_NEG_INF`) keeps entropy terms such as ``DiscreteSACLoss``'s ``prob * log_prob`` finite.
        map_bank: for compact observations, the env's ``map_bank``: a :class:`~keys_rl.envs.MapBank` of it runs
            before the network (full observations pass it unchanged).

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> env = SemanticMapEnv(batch_size=3, seed=0)
        >>> actor = make_actor(GCNPolicyNet(class_vectors(env.ontology.classes)))
        >>> env.rollout(10, actor, break_when_all_done=True)["action"].shape[0]
        3
    """
    if sampler not in SAMPLERS or (sampler == "torchrl" and uniform is not None):
        raise ConfigError("sampler", sampler, f"one of {', '.join(SAMPLERS)} ('torchrl' draws from the global RNG: "
                          "no uniform source)", "sampler='inverse_cdf'")
    module = MapReader(net, in_keys=list(policy_in_keys(net) if in_keys is None else in_keys), out_keys=[K.LOGITS])
    if map_bank is not None:
        module = TensorDictSequential(MapBank(map_bank), module)
    kwargs = {k: v for k, v in (("uniform", uniform), ("neg_inf", neg_inf)) if v is not None}
    return ProbabilisticActor(
        module,
        in_keys={"logits": K.LOGITS, "mask": mask_key},
        out_keys=[K.ACTION],
        distribution_class=SAMPLERS[sampler],
        distribution_kwargs=kwargs or None,
        return_log_prob=True,
        log_prob_key=K.SAMPLE_LOG_PROB,
        default_interaction_type=InteractionType.RANDOM,
    )


#: the action distributions of :func:`make_actor` by :attr:`~keys_rl.compute.Compute.sampler`
SAMPLERS = {"inverse_cdf": InverseCDFMaskedCategorical, "torchrl": MaskedCategorical}
#: the networks of the ``model`` config group (``model.name``), as :func:`build_net` builds them
MODELS = {"gcn": FastGCNPolicyNet, "pyg": PyGPolicyNet}
#: the network classes :func:`policy_net` finds inside an actor
POLICY_NETS = (GCNPolicyNet, PyGPolicyNet)


def build_net(model_cfg: Mapping, vectors: Tensor, compute: Compute | None = None) -> GCNPolicyNet | PyGPolicyNet:
    """The policy network of a ``model`` config node on the class table ``vectors [C, d]``.

    The one place that picks the network's form for training, evaluation and checkpoints, by
    ``compute`` (default :class:`~keys_rl.compute.Compute`'s ``fastest``): ``model.name`` ``gcn``
    (the default when absent) gives :class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` (with
    ``compute.dedup_nodes``) where ``compute.fast_net``, else the reference
    :class:`~keys_rl.nn.gcn.GCNPolicyNet` (the same parameters and ``state_dict``); ``pyg`` gives
    :class:`~keys_rl.nn.pyg.PyGPolicyNet` in every mode.

    Raises:
        ConfigError: an unknown ``model.name`` (the message names :data:`MODELS`).

    Example:
        >>> import torch
        >>> net = build_net({"gcn_channels": [64], "mlp_channels": [64, 32]}, torch.zeros(5, 8))
        >>> type(net).__name__, [tuple(m.weight.shape) for m in net.mlp]
        ('FastGCNPolicyNet', [(64, 128), (32, 64), (1, 32)])
        >>> type(build_net({}, torch.zeros(5, 8), Compute("reference"))).__name__
        'GCNPolicyNet'
    """
    compute = Compute() if compute is None else compute
    name = model_cfg.get("name", "gcn")
    if name not in MODELS:
        raise ConfigError("model.name", name, f"one of {', '.join(MODELS)} (conf/model/<name>.yaml)", "model=pyg")
    if name == "gcn":
        if not compute.fast_net:
            return GCNPolicyNet.from_config(model_cfg, vectors)
        return FastGCNPolicyNet.from_config(model_cfg, vectors, dedup_nodes=compute.dedup_nodes)
    return MODELS[name].from_config(model_cfg, vectors)


def build_actor(model_cfg: Mapping, vocab_cfg, ontology, compute: Compute | None = None) -> ProbabilisticActor:
    """The actor of a run's config: class vectors of ``ontology`` from ``vocab_cfg``, net from ``model_cfg``.

    Example:
        >>> from keys_rl.world import Ontology
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, Ontology.load("paper"))
        >>> sum(p.numel() for p in actor.parameters())
        13633
    """
    compute = Compute() if compute is None else compute
    return make_actor(build_net(model_cfg, class_vectors(list(ontology.classes), vocab_cfg), compute),
                      sampler=compute.sampler)


def policy_net(actor: nn.Module) -> GCNPolicyNet | PyGPolicyNet:
    """The policy network (one of :data:`POLICY_NETS`) inside an actor from :func:`make_actor` (or the network)."""
    for m in actor.modules():
        if isinstance(m, POLICY_NETS):
            return m
    raise TypeError(f"no {' or '.join(c.__name__ for c in POLICY_NETS)} inside {type(actor).__name__}")

