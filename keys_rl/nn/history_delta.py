r"""Where the history features change a one-layer GCN's embeddings: the messages of the nonzero history rows.

With ``history=True`` the first GCN layer reads :math:`[\mathbf{Y} \,\|\, \mathbf{H}]`, so its
pre-activation is :math:`\hat{\mathbf{A}}_n\mathbf{Y}\boldsymbol{\Theta}_Y + \hat{\mathbf{A}}_n\mathbf{H}\boldsymbol{\Theta}_H`.
The second term is zero at every node :math:`i` whose closed neighbourhood
:math:`\{i\} \cup \mathcal{N}(i)` holds no nonzero history row: there the embedding (and with a
single GCN layer the logit) is exactly the memoryless one, the same for every row holding the
same map and target. After a few goals only a few dozen of a paper map's 1,500 nodes have a
nonzero history row (visited poses, checked landmarks), so
:meth:`~keys_rl.nn.FastGCNPolicyNet.forward` computes the memoryless logits once per distinct
(map, target) and recomputes only the nodes :func:`history_messages` reaches
(``tests/test_history.py`` checks the logits and gradients against the reference).

Example:
    >>> import torch
    >>> from keys_rl.nn.gcn import gcn_norm
    >>> ei, em = torch.tensor([[[0, 1], [1, 2]]]), torch.ones(1, 2, dtype=torch.bool)  # a chain 0 - 1 - 2 - 3
    >>> norm = gcn_norm(ei, em, 4)
    >>> history = torch.zeros(2, 4, 3)
    >>> history[1, 0, 0] = 1.0  # row 1 (the same map) visited node 0
    >>> entry, to, frm, weight = history_messages(history, torch.tensor([0, 0]), *norm)
    >>> entry.tolist(), sorted(to.tolist())  # node 0 of row 1 (flat 4) reaches itself and node 1 (flat 5)
    ([4], [4, 5])
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["history_messages"]


def history_messages(history: Tensor, inverse: Tensor, tgt: Tensor, src: Tensor, w: Tensor, self_w: Tensor
                     ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    r"""The messages :math:`\hat{A}_{n,ij} \mathbf{h}_j` of the nonzero history rows :math:`\mathbf{h}_j`, self-loops included.

    Args:
        history: ``[B, N, f]`` per-row node features.
        inverse: ``[B]`` the distinct map of each row (``layout_groups``' second output; ``arange(B)``
            when every row is its own map).
        tgt, src, w, self_w: :func:`~keys_rl.nn.gcn.gcn_norm` of the ``U`` distinct maps (flat ids ``u * N + i``).

    Returns:
        ``(entry, to, frm, weight)``: ``entry [S]`` the flat ids ``b * N + j`` of the nonzero history
        rows; for each message ``k``, its target ``to[k]`` (flat ``b * N + i``), its source ``entry[frm[k]]``
        and its weight ``weight[k]``. The nodes in ``to`` are exactly those whose first-layer history
        term can be nonzero.
    """
    B, N = history.shape[:2]
    dev = history.device
    entry = history.ne(0).any(-1).reshape(-1).nonzero().squeeze(-1)  # [S]
    row, node = entry // N, entry % N
    shared = inverse[row] * N + node  # the same node in its map's representative
    count = torch.bincount(src, minlength=self_w.numel())
    start = count.cumsum(0) - count
    order = torch.argsort(src, stable=True)  # directed edges grouped by source
    deg = count[shared]
    frm = torch.repeat_interleave(torch.arange(entry.numel(), device=dev), deg)
    offset = torch.arange(frm.numel(), device=dev) - (deg.cumsum(0) - deg)[frm]
    edge = order[start[shared][frm] + offset]
    to = row[frm] * N + tgt[edge] % N
    self_loop = torch.arange(entry.numel(), device=dev)
    return entry, torch.cat([entry, to]), torch.cat([self_loop, frm]), torch.cat([self_w[shared], w[edge]])
