r"""Target–landmark similarity: an explicit per-node feature of how near the target's word vector is to the map's.

The paper's network meets the target only in the MLP, :math:`f_1([\mathbf{z}_i \,\|\,
\mathbf{z}_{\mathrm{target}}])`, which must learn the target-to-furniture associations from the
training targets alone. This option (``model.similarity``, off by default) adds a direct,
parameter-light comparison of the target's word vector :math:`\mathbf{y}_t` with every node's,
summed over each node's closed neighbourhood with Kipf's normalisation (so a pose node, whose own
vector is zero, reads the landmarks it sees), and feeds it to the MLP's first layer:

.. math::

    \mathbf{g}_i = \big(\hat{\mathbf{A}}_n\, \mathbf{Y}\mathbf{V}\big)_i, \qquad
    \mathbf{s}_i = \mathbf{g}_i \odot (\mathbf{y}_t \mathbf{U}), \qquad
    f_1 = \mathbf{W}_z \mathbf{z}_i + \mathbf{W}_t \mathbf{z}_{\mathrm{target}} + \mathbf{W}_s \mathbf{s}_i + \mathbf{b}

``similarity="bilinear"`` (the one form): :math:`\mathbf{U}, \mathbf{V} \in \mathbb{R}^{d \times r}` learned
(``similarity_rank`` :math:`r`), so each output of :math:`\mathbf{W}_s \mathbf{s}_i` is a rank-:math:`r`
bilinear form :math:`\sum_j \hat{A}_{n,ij}\, \mathbf{y}_t^\top \mathbf{U} \mathrm{diag}(\mathbf{w}) \mathbf{V}^\top
\mathbf{y}_j`, linear in the target's vector: an unseen target scores the landmarks as the
training targets near it in word-vector space do. (A parameter-free ``"cosine"`` form was removed in
issue #31: it did not help, ``docs/results.md``.)

:math:`\mathbf{W}_s` is :attr:`TargetSimilarity.lin` (no bias), kept apart from the first MLP layer so
that layer keeps the paper's shape. :class:`~keys_rl.nn.gcn.GCNPolicyNet` computes it on every node,
:class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` on the nodes that need a logit, the table
:math:`\hat{\mathbf{A}}_n \mathbf{Y}\mathbf{V}` once per distinct map like the node embeddings.

Example:
    >>> import torch
    >>> sim = TargetSimilarity("bilinear", dim=4, rank=2, hidden=3)
    >>> vectors = torch.tensor([[0.0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]])  # pose token, two classes
    >>> g = sim.node_table(vectors)[None]  # one map whose nodes are the three classes, not propagated
    >>> s = sim.combine(g, sim.target_vectors(vectors, torch.tensor([1])))
    >>> s.shape, bool(s[0, 0].eq(0).all())  # the pose token's zero vector compares to nothing
    (torch.Size([1, 3, 2]), True)
"""

from __future__ import annotations

from torch import Tensor, nn

from keys_rl.errors import ConfigError, check_int

__all__ = ["SIMILARITIES", "TargetSimilarity"]

#: the values of ``model.similarity`` that turn the feature on
SIMILARITIES = ("bilinear",)


class TargetSimilarity(nn.Module):
    r"""The similarity feature :math:`\mathbf{s}_i` and its weights :math:`\mathbf{W}_s` (see the module docstring).

    Args:
        mode: ``"bilinear"``.
        dim: word-vector size :math:`d`.
        rank: :math:`r`, the bilinear form's rank.
        hidden: output size of :attr:`lin`, the first MLP layer's width.

    Shapes:
        - :meth:`node_table`: ``[C, d] -> [C, r]``
        - :meth:`target_vectors`: ``[C, d], [B] -> [B, r]``
        - :meth:`combine`: ``[B, N, r]`` or ``[N, r]``, ``[B, r] -> [B, N, r]``
    """

    def __init__(self, mode: str, dim: int, rank: int, hidden: int):
        super().__init__()
        if mode not in SIMILARITIES:
            removed = " (the cosine form was removed in issue #31: it did not help, docs/results.md)" \
                if mode == "cosine" else ""
            raise ConfigError("model.similarity", mode, f"false or {' or '.join(SIMILARITIES)}{removed}",
                              "model.similarity=bilinear")
        self.mode = mode
        rank = check_int(rank, "model.similarity_rank", fix="model.similarity_rank=8")
        self.target_proj = nn.Linear(dim, rank, bias=False)  # U
        self.node_proj = nn.Linear(dim, rank, bias=False)  # V
        self.lin = nn.Linear(rank, hidden, bias=False)  # W_s

    def node_table(self, class_vectors: Tensor) -> Tensor:
        """Each class's comparison vector ``Y V``, before the propagation."""
        return self.node_proj(class_vectors)

    def target_vectors(self, class_vectors: Tensor, target: Tensor) -> Tensor:
        """The targets' comparison vectors ``y_t U``."""
        return self.target_proj(class_vectors[target])

    def combine(self, g: Tensor, u: Tensor) -> Tensor:
        """:math:`\\mathbf{s}` ``[B, N, r]`` from propagated node vectors ``g [B, N, r]`` (or ``[N, r]``, the same for
        every row) and target vectors ``u [B, r]``."""
        return (g[None] if g.ndim == 2 else g) * u[:, None]

    def extra_repr(self) -> str:
        return self.mode
