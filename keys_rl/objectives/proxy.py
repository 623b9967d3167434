r"""The proxy pre-training loss (paper: "A Proxy Task for Pre-Training the Policy Network").

:class:`ProxyLoss` trains the navigation policy's per-node logits to say which poses see
an instance of a query class. It depends on an interface, not on a network class: any
actor that samples a ``MaskedCategorical`` from per-node logits (such as the actor of
:func:`keys_rl.nn.make_actor`), or any logits network with the positional signature
``network(node_class, edge_index, edge_mask, target, mask) -> [B, N]`` that
:func:`~keys_rl.nn.make_actor` wraps (such as :class:`~keys_rl.nn.GCNPolicyNet`).
:meth:`ProxyLoss.pose_logits` scores the poses of a batch with either.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from keys_rl import keys as K
from keys_rl.nn import masked_categorical_keys

__all__ = ["NETWORK_IN_KEYS", "ProxyLoss"]

#: the entries a positional logits network reads, in order (the last one: the nodes to score)
NETWORK_IN_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.POSE_MASK)


class ProxyLoss(LossModule):
    r"""Binary cross-entropy of the proxy pre-training task (paper: "A Proxy Task").

    For a minibatch of proxy maps and one query class :math:`c` (the ``target`` entry),
    the policy network's per-pose logits :math:`p_i` are trained to say whether pose
    :math:`i` sees an instance of :math:`c`:

    .. math::

        \mathcal{L} = -\frac{1}{|\mathcal{X}|}\sum_{i \in \mathcal{X}}
            y_i \log \sigma(p_i) + (1 - y_i) \log(1 - \sigma(p_i))

    over the pose nodes :math:`\mathcal{X}` only. Landmark nodes never enter the loss. With a ``proxy_weight`` entry
    :math:`m_i` (optional; :func:`keys_rl.pretrain.proxy_batch` writes it when it merges
    poses that have the same logits) only the poses with :math:`m_i > 0` are scored and the
    mean is weighted, :math:`\sum_i m_i \ell_i / \sum_i m_i`: a pose that stands for
    :math:`m_i` poses with the same logit and label counts :math:`m_i` times.

    Args:
        actor_network: the network to train, the same weights the navigation task uses: an
            actor sampling a ``MaskedCategorical`` from per-node logits (e.g.
            :func:`keys_rl.nn.make_actor`'s; it is run with the poses as its mask) or a
            logits network ``network(node_class, edge_index, edge_mask, target, mask)``
            (e.g. :class:`~keys_rl.nn.GCNPolicyNet`; see :meth:`pose_logits`).

    Input keys (rename with :meth:`set_keys`): ``proxy_label`` (``[B, N]`` bool),
    ``pose_mask``, optionally ``proxy_weight`` (``[B, N]`` float) and the network's
    observation keys (``target`` holds the query class).

    Returns:
        a TensorDict with ``loss_proxy`` (scalar).

    Example:
        >>> import torch
        >>> from keys_rl.nn import build_actor, policy_net
        >>> from keys_rl.world import Ontology
        >>> from keys_rl.pretrain import proxy_batch
        >>> from keys_rl.world import WorldConfig
        >>> onto = Ontology.load("paper")
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, onto)
        >>> batch = proxy_batch(4, WorldConfig(num_poses=50), onto, torch.Generator().manual_seed(0))
        >>> loss = ProxyLoss(actor)(batch)["loss_proxy"]
        >>> loss.shape, torch.equal(loss, ProxyLoss(policy_net(actor))(batch)["loss_proxy"])
        (torch.Size([]), True)
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys of :class:`ProxyLoss`.

        Attributes:
            label: per-node proxy labels. Defaults to ``"proxy_label"``.
            pose_mask: which nodes are poses. Defaults to ``"pose_mask"``.
            weight: optional per-pose weights of the mean. Defaults to ``"proxy_weight"``.
        """

        label: NestedKey = K.PROXY_LABEL
        pose_mask: NestedKey = K.POSE_MASK
        weight: NestedKey = K.PROXY_WEIGHT

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network):
        super().__init__()
        self.actor_network = actor_network

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @staticmethod
    def pose_logits(network, tensordict: TensorDictBase, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Per-node logits ``[B, N]`` of ``network`` with the poses (``pose_mask``) as the nodes to score.

        Args:
            network: an actor whose last module samples a ``MaskedCategorical`` from
                ``(logits, mask)`` entries (run by ``get_dist_params`` on a copy of
                ``tensordict`` whose mask entry is ``mask``), or a logits network, called as
                ``network(*(tensordict[k] for k in NETWORK_IN_KEYS[:-1]), mask)``.
            tensordict: the batch (the map, ``target`` and ``pose_mask``).
            mask: ``[B, N]`` the nodes to score (default: ``pose_mask``); logits elsewhere are
                whatever the network gives there (0 for :class:`~keys_rl.nn.FastGCNPolicyNet`).
        """
        mask = tensordict.get(K.POSE_MASK) if mask is None else mask
        keys = masked_categorical_keys(network)
        if keys is None:
            return network(*(tensordict.get(k) for k in NETWORK_IN_KEYS[:-1]), mask)
        logits_key, mask_key = keys
        inputs = tensordict.select(*network.in_keys, strict=False)
        inputs.set(mask_key, mask)
        return network.get_dist_params(inputs).get(logits_key)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``loss_proxy`` of a ``[B]`` batch of proxy maps."""
        pose = tensordict.get(self.tensor_keys.pose_mask)
        weight = tensordict.get(self.tensor_keys.weight, None)
        scored = pose if weight is None else pose & (weight > 0)
        logits = self.pose_logits(self.actor_network, tensordict, scored)[scored]
        label = tensordict.get(self.tensor_keys.label)[scored].to(logits.dtype)
        bce = torch.nn.functional.binary_cross_entropy_with_logits
        if weight is None:
            loss = bce(logits, label)
        else:
            w = weight[scored].to(logits.dtype)
            loss = bce(logits, label, weight=w, reduction="sum") / w.sum()
        return TensorDict({"loss_proxy": loss}, batch_size=[])
