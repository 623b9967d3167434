r"""The critic: a state-value head on the policy network's GCN embedding, as a TorchRL ``TensorDictModule``.

Actor-critic algorithms (``algo=ppo|a2c``, :mod:`keys_rl.algos`) need :math:`V(s)`, the
expected return from an observation: a map, a target and the poses still allowed
(``action_mask``: the visited ones are masked out). :class:`GCNValueNet` reads it with the
policy's own graph layers (:meth:`~keys_rl.nn.gcn.GCNPolicyNet.embed` and
:meth:`~keys_rl.nn.gcn.GCNPolicyNet.embed_target`), scores every node against the target,

.. math::

    \mathbf{h}_i = \mathrm{ReLU}(\mathbf{W}[\mathbf{z}_i \,\|\, \mathbf{z}_{\mathrm{target}}] + \mathbf{b}),

pools :math:`\mathbf{h}_i` over the allowed nodes (mean and max) and maps the pooled
features to one value with a small MLP. The value of a state depends on how likely the
target is near the poses still open, so the node-target pairing comes before the pooling.

The trunk (the graph layers) is either **separate** (default): a copy of the actor's
network at construction (its initial or pre-trained weights), trained only by the value
loss, or **shared** (``share_trunk=True``): the actor's own network, trained by both
losses. PPO and A2C use the separate trunk by default: the value loss then cannot move
the features the policy reads (its targets and scale differ from the policy gradient's),
and the GCN trunk is small, so the copy costs one more propagation of each distinct map.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

from keys_rl import keys as K
from keys_rl.errors import ConfigError, check_int
from keys_rl.nn.actor import policy_net

__all__ = ["CRITIC_IN_KEYS", "GCNValueNet", "build_critic"]

#: observation keys the critic reads, in the order of :meth:`GCNValueNet.forward`
CRITIC_IN_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK)


class GCNValueNet(nn.Module):
    r"""State value :math:`V(s)` of padded map observations, on a policy network's GCN trunk.

    Args:
        trunk: a policy network of :mod:`keys_rl.nn` (it provides ``embed``, ``embed_target``
            and an MLP head ``mlp`` whose input width is twice the embedding width). Its
            MLP head is never called here.
        hidden: width of the node-target features and of the value MLP.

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

    def __init__(self, trunk: nn.Module, hidden: int = 64):
        super().__init__()
        check_int(hidden, "algo.critic.hidden", fix="e.g. algo.critic.hidden=64")
        self.trunk = trunk
        self.width = trunk.mlp[0].in_features // 2
        self.node = nn.Linear(2 * self.width, hidden)
        self.head = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor,
                action_mask: Tensor) -> Tensor:
        *batch, N = node_class.shape
        E = edge_mask.shape[-1]
        z = self.trunk.embed(node_class.reshape(-1, N), edge_index.reshape(-1, 2, E), edge_mask.reshape(-1, E))
        z_target = self.trunk.embed_target(target.reshape(-1))  # [B, F]
        F = self.width
        # W [z_i || z_t] + b = W_node z_i + (W_target z_t + b): the target half once per row
        h = torch.relu(z @ self.node.weight[:, :F].T + (z_target @ self.node.weight[:, F:].T + self.node.bias)[:, None])
        mask = action_mask.reshape(-1, N, 1)
        mean = (h * mask).sum(1) / mask.sum(1).clamp_min(1)
        top = h.masked_fill(~mask, 0.0).amax(1)  # h >= 0, so masked nodes at 0 never exceed an allowed one
        return self.head(torch.cat([mean, top], -1)).view(*batch, 1)

    def extra_repr(self) -> str:
        return f"width={self.width}"


def build_critic(critic_cfg: Mapping, actor: nn.Module) -> TensorDictModule:
    """The critic of an ``algo.critic`` config node on ``actor``'s network, writing ``state_value [*, 1]``.

    Args:
        critic_cfg: ``share_trunk`` (bool: the actor's network itself, else a copy of it)
            and ``hidden`` (int), as in ``conf/algo/ppo.yaml``.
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
    return TensorDictModule(GCNValueNet(trunk, int(critic_cfg["hidden"])), in_keys=list(CRITIC_IN_KEYS),
                            out_keys=[K.STATE_VALUE])
