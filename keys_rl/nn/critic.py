r"""The critic: a state-value head on the policy network's GCN embedding, as a TorchRL ``TensorDictModule``.

Actor-critic algorithms (``algo=ppo|a2c``, :mod:`keys_rl.algos`) need :math:`V(s)`, the
expected return from an observation: a map, a target and the poses still allowed
(``action_mask`` :math:`M`: the visited ones are masked out). :class:`GCNValueNet` reads it with the
policy's own graph layers (:meth:`~keys_rl.nn.gcn.GCNPolicyNet.embed` and
:meth:`~keys_rl.nn.gcn.GCNPolicyNet.embed_target`), pools the node embeddings over the
allowed nodes twice, once attending to the target and once uniformly,

.. math::

    \alpha_i = \operatorname{softmax}_{i \in M}\big(\mathbf{z}_i^\top \mathbf{W}_q \mathbf{z}_{\mathrm{target}}\big),
    \qquad
    V(s) = \mathrm{MLP}\Big(\big[\textstyle\sum_{i \in M} \alpha_i \mathbf{z}_i \,\big\|\,
        \frac{1}{|M|}\sum_{i \in M} \mathbf{z}_i \,\big\|\, \mathbf{z}_{\mathrm{target}}\big]\Big),

so the value depends on the target, on the map around the poses still open, and on how
many are left. Every term is linear in :math:`\mathbf{z}`, so rows holding the same map
(:func:`~keys_rl.nn.shared_maps.map_groups`: the fixed training layout) read one
``[N, F]`` embedding without copying it per row.

The trunk (the graph layers) is either **separate** (default): a copy of the actor's
network at construction (its initial or pre-trained weights), trained only by the value
loss, or **shared** (``share_trunk=True``): the actor's own network, trained by both
losses. PPO and A2C use the separate trunk by default: the value loss then cannot move
the features the policy reads (its targets and scale differ from the policy gradient's),
and the GCN trunk is small, so the copy costs one more propagation of each distinct map.
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Mapping

import torch
from torch import Tensor, nn

from keys_rl import keys as K
from keys_rl.errors import ConfigError, check_int
from keys_rl.nn.actor import MapReader, policy_net
from keys_rl.nn.shared_maps import map_groups

__all__ = ["CRITIC_IN_KEYS", "GCNValueNet", "build_critic"]

#: observation keys the critic reads, in the order of :meth:`GCNValueNet.forward`
CRITIC_IN_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK, K.MAP_ID)


class GCNValueNet(nn.Module):
    r"""State value :math:`V(s)` of padded map observations, on a policy network's GCN trunk (module docstring).

    Args:
        trunk: a policy network of :mod:`keys_rl.nn` (it provides ``embed``, ``embed_target``
            and an MLP head ``mlp`` whose input width is twice the embedding width). Its
            MLP head is never called here.
        hidden: width of the value MLP's hidden layer.

    Shapes:
        - **node_class:** ``[*, N]``; **edge_index:** ``[*, 2, E]``; **edge_mask:** ``[*, E]``
        - **target:** ``[*]``; **action_mask:** ``[*, N]`` the nodes pooled over
        - **output:** ``[*, 1]`` the state value

    Example:
        >>> import torch
        >>> from keys_rl.nn import GCNPolicyNet
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> critic = GCNValueNet(GCNPolicyNet(torch.randn(5, 8)), hidden=16)
        >>> maps = (torch.tensor([[0, 0, 3, 4]]), torch.tensor([[[0, 2, 3], [1, 0, 1]]]), torch.ones(1, 3, dtype=torch.bool))
        >>> critic(*maps, torch.tensor([1]), torch.tensor([[True, True, False, False]])).shape
        torch.Size([1, 1])
    """

    #: at most this many distinct maps in a batch are read in place (else every row gets a copy of its map's embedding)
    max_shared_maps: int = 8

    def __init__(self, trunk: nn.Module, hidden: int = 64):
        super().__init__()
        check_int(hidden, "algo.critic.hidden", fix="e.g. algo.critic.hidden=64")
        self.trunk = trunk
        # embed's keyword saying the maps are distinct, for a trunk that shares maps itself (else none)
        self._distinct = {"dedup": False} if "dedup" in inspect.signature(trunk.embed).parameters else {}
        self.width = F = trunk.mlp[0].in_features // 2
        self.query = nn.Linear(F, F, bias=False)
        self.head = nn.Sequential(nn.Linear(3 * F, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor,
                action_mask: Tensor, map_id: Tensor | None = None) -> Tensor:
        *batch, N = node_class.shape
        E = edge_mask.shape[-1]
        maps = (node_class.reshape(-1, N), edge_index.reshape(-1, 2, E), edge_mask.reshape(-1, E))
        B = maps[0].shape[0]
        z, inverse = self._embed(maps, None if map_id is None else map_id.reshape(-1))
        z_target = self.trunk.embed_target(target.reshape(-1))  # [B, F]
        mask = action_mask.reshape(B, N)
        open_ = mask | ~mask.any(-1, keepdim=True)  # a row without allowed nodes (never from the env) attends to all
        attend = torch.softmax(self._rows(z, inverse, self.query(z_target)).masked_fill(~open_, float("-inf")), -1)
        uniform = mask / mask.sum(-1, keepdim=True).clamp_min(1)
        pooled = [self._pool(z, inverse, w) for w in (attend, uniform)]
        return self.head(torch.cat([*pooled, z_target], -1)).view(*batch, 1)

    def _embed(self, maps: tuple[Tensor, Tensor, Tensor], map_id: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``(z [U, N, F], inverse [B])``: the trunk's embeddings of the maps, row ``b`` reading ``z[inverse[b]]``.

        The maps are grouped here once (by the env's ``map_id``, else compared: :func:`map_groups`); a trunk that shares maps
        itself (its ``embed`` takes ``dedup``) is told they are already distinct, so it does
        not search them again. With more than :attr:`max_shared_maps` distinct maps every
        row gets its own copy of its map's embedding (``U == B``).
        """
        B = maps[0].shape[0]
        rows = torch.arange(B, device=maps[0].device)
        groups = map_groups(map_id, *maps)
        if groups is None:
            return self.trunk.embed(*maps, **self._distinct), rows  # [B, N, F]
        first, inverse = groups
        if first.numel() <= self.max_shared_maps:
            return self.trunk.embed(*(t[first] for t in maps), **self._distinct), inverse  # [U, N, F]
        if self._distinct:  # the trunk's own sharing, done with the groups found above
            return self.trunk.embed(*(t[first] for t in maps), **self._distinct).index_select(0, inverse), rows
        return self.trunk.embed(*maps), rows

    @staticmethod
    def _rows(z: Tensor, inverse: Tensor, vectors: Tensor) -> Tensor:
        """``[B, N]``: ``z[inverse[b], i] . vectors[b]``."""
        if z.shape[0] == inverse.numel():  # one map per row
            return torch.bmm(z, vectors[:, :, None]).squeeze(-1)
        U, N, F = z.shape
        every = (z.reshape(U * N, F) @ vectors.T).view(U, N, -1)  # [U, N, B]: every map against every row
        return every[inverse, :, torch.arange(inverse.numel(), device=z.device)]

    @staticmethod
    def _pool(z: Tensor, inverse: Tensor, weights: Tensor) -> Tensor:
        """``[B, F]``: ``sum_i weights[b, i] z[inverse[b], i]``."""
        if z.shape[0] == inverse.numel():
            return torch.bmm(weights[:, None], z).squeeze(1)
        per_map = torch.zeros(z.shape[0], *weights.shape, dtype=weights.dtype, device=weights.device)
        per_map[inverse, torch.arange(inverse.numel(), device=z.device)] = weights  # [U, B, N], row b in its map
        return torch.bmm(per_map, z).sum(0)

    def extra_repr(self) -> str:
        return f"width={self.width}"


def build_critic(critic_cfg: Mapping, actor: nn.Module) -> MapReader:
    """The critic of an ``algo.critic`` config node on ``actor``'s network, writing ``state_value [*, 1]``.

    Args:
        critic_cfg: ``share_trunk`` (bool: the actor's network itself, else a copy of it)
            and ``hidden`` (int, the value MLP's width), as in ``conf/algo/_actor_critic.yaml``.
        actor: an actor from :func:`keys_rl.nn.build_actor` (or its network).

    Raises:
        ConfigError: ``share_trunk`` is not a bool.

    Example:
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.nn import build_actor
        >>> env = SemanticMapEnv(batch_size=2, seed=0)
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, env.ontology)
        >>> critic = build_critic({"share_trunk": False, "hidden": 64}, actor)
        >>> critic(env.reset())["state_value"].shape
        torch.Size([2, 1])
        >>> critic.module.trunk is policy_net(actor)
        False
    """
    share = critic_cfg["share_trunk"]
    if not isinstance(share, bool):
        raise ConfigError("algo.critic.share_trunk", share, "true or false", "e.g. algo.critic.share_trunk=false")
    net = policy_net(actor)
    trunk = net if share else copy.deepcopy(net)
    return MapReader(GCNValueNet(trunk, int(critic_cfg["hidden"])), in_keys=list(CRITIC_IN_KEYS),
                     out_keys=[K.STATE_VALUE])
