r"""A policy that hedges: the target-aware network's logits, pulled towards a target-blind network's
when the target's word vector is far from every target the aware network trained on.

A target-aware policy reads the target's word vector; on a word far from all its training targets
that vector can send it confidently to the wrong furniture, where a target-blind policy (the same
network trained with the target embedding zeroed, ``model.target_blind=true``) searches the
furniture-rich poses that are good for anything. :class:`HedgedPolicyNet` mixes the two per episode:

.. math::

    s = \max_{t \in \mathcal{T}} \cos(\mathbf{y}_{\mathrm{target}}, \mathbf{y}_t), \qquad
    g = g_{\max}\,\mathrm{clamp}\!\left(\frac{s - s_0}{s_1 - s_0}, 0, 1\right), \qquad
    \ell_i = g\,\ell^{\mathrm{aware}}_i + (1 - g)\,\ell^{\mathrm{blind}}_i

with :math:`\mathcal{T}` the aware network's training targets (their vectors are stored, so the
gate does not depend on class ids), :math:`s_0 < s_1` the two thresholds and :math:`g_{\max}` the
weight of a familiar word (default 1). A training target has :math:`s = 1` and, with
:math:`s_1 \le 1` and :math:`g_{\max} = 1`, the aware network's logits exactly; a word with
:math:`s \le s_0` gets the blind network's. With thresholds below -1 every word gets
:math:`g_{\max}`: a fixed ensemble of the two networks, the control that tells what the similarity adds. Mixing logits is a product of the two distributions
(the geometric mixture), so the env's mask applies as to either network. Both networks are
trained as they are (nothing here changes the paper's network or its weights); the thresholds are
chosen on held-out folds that are not reported (``scripts/household_folds.py``).

Example:
    >>> import torch
    >>> from keys_rl.nn import GCNPolicyNet
    >>> table = torch.randn(6, 8).index_fill(0, torch.tensor([0]), 0.0)
    >>> aware, blind = GCNPolicyNet(table), GCNPolicyNet(table, target_blind=True)
    >>> net = HedgedPolicyNet(aware, blind, train_targets=torch.tensor([3, 4]), low=0.2, high=0.9)
    >>> net.gate(torch.tensor([3, 5])).tolist()[0]                    # a training target: the aware net
    1.0
    >>> node_class, edges = torch.tensor([[0, 0, 1, 2]]), torch.tensor([[[0, 2, 3], [1, 0, 1]]])
    >>> args = (node_class, edges, torch.ones(1, 3, dtype=torch.bool), torch.tensor([3]))
    >>> torch.equal(net(*args), aware(*args))
    True
"""

from __future__ import annotations

from torch import Tensor, nn

from keys_rl.errors import ConfigError

__all__ = ["HedgedPolicyNet", "max_similarity"]


def max_similarity(vectors: Tensor, reference: Tensor) -> Tensor:
    """``[n]``: the largest cosine similarity of each row of ``vectors [n, d]`` to the rows of ``reference [m, d]``.

    Example:
        >>> import torch
        >>> max_similarity(torch.tensor([[1.0, 0.0], [1.0, 1.0]]), torch.tensor([[2.0, 0.0], [0.0, 1.0]])).tolist()
        [1.0, 0.7071067690849304]
    """
    a = nn.functional.normalize(vectors, dim=-1)
    b = nn.functional.normalize(reference, dim=-1)
    return (a @ b.T).amax(-1).clamp(-1.0, 1.0)


class HedgedPolicyNet(nn.Module):
    """Logits of a target-aware and a target-blind policy network, mixed by the target's familiarity.

    Args:
        aware: a policy network (e.g. :class:`~keys_rl.nn.GCNPolicyNet`) that reads the target.
        blind: a network over the same class ids, trained target-blind.
        train_targets: ``[T]`` class ids (in ``aware``'s class table) of the targets it trained on.
        low, high: the similarity thresholds :math:`s_0 < s_1` of the gate (module docstring).
        top: the aware network's weight :math:`g_{\max}` in ``[0, 1]`` for a word at or above ``high``.

    Both networks take the same positional inputs (node classes, edges, edge mask, target, ...);
    the forward passes them on and mixes the two ``[*, N]`` logits.
    """

    def __init__(self, aware: nn.Module, blind: nn.Module, train_targets: Tensor, low: float, high: float,
                 top: float = 1.0):
        super().__init__()
        if not (isinstance(low, (int, float)) and isinstance(high, (int, float)) and low < high):
            raise ConfigError("hedge thresholds", (low, high), "two numbers low < high (cosine similarities)",
                              "e.g. low=0.3 high=0.8")
        if not (isinstance(top, (int, float)) and 0.0 <= top <= 1.0):
            raise ConfigError("hedge top", top, "a weight in [0, 1]", "e.g. top=1.0 (the aware network on familiar words)")
        if aware.class_vectors.shape != blind.class_vectors.shape:
            raise ConfigError("hedge blind network", tuple(blind.class_vectors.shape),
                              f"the aware network's class table shape {tuple(aware.class_vectors.shape)}",
                              "train both networks on the same ontology and vocabulary")
        self.aware, self.blind, self.low, self.high, self.top = aware, blind, float(low), float(high), float(top)
        self.register_buffer("reference", aware.class_vectors[train_targets].detach().clone())

    @property
    def class_vectors(self) -> Tensor:
        return self.aware.class_vectors

    def gate(self, target: Tensor) -> Tensor:
        """``[*]`` the aware network's weight :math:`g` for target class ids ``[*]``."""
        s = max_similarity(self.class_vectors[target.reshape(-1)], self.reference)
        return (self.top * ((s - self.low) / (self.high - self.low)).clamp(0.0, 1.0)).reshape(target.shape)

    def forward(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor, *rest) -> Tensor:
        g = self.gate(target)[..., None]
        aware = self.aware(node_class, edge_index, edge_mask, target, *rest)
        if bool((g == 1).all()):  # every row familiar: the aware network alone (bit for bit)
            return aware
        return g * aware + (1 - g) * self.blind(node_class, edge_index, edge_mask, target, *rest)

    def extra_repr(self) -> str:
        return f"targets={len(self.reference)}, low={self.low}, high={self.high}, top={self.top}"
