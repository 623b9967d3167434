r"""Posteriors of the searchers that know less than the exact oracle: the prior of ``P``, or not the target.

Notation as in :mod:`keys_rl.world.spawn`: landmark :math:`l` of class :math:`c_l`,
:math:`\mathcal{N}(i)` the landmarks seen from pose :math:`i`, :math:`\mathcal{C}` the
landmarks seen from a visited pose (a failed visit: known to hold no instance), and the
episode's law: the target's instances are independent Bernoulli draws, conditioned on at
least one (the target is uniform among the classes present in the map). A greedy searcher
picks the pose with the largest posterior probability of seeing an instance.

**Prior searcher** (``oracle_prior``, :func:`prior_scores`). It knows the ontology (which
furniture classes :math:`A_t` the target may spawn near) and the prior of the hidden model,
:math:`\theta_c = P(t \mid c) \sim U(a, b)` independently for each allowed class
(:func:`~keys_rl.world.generator.sample_spawn_model`), not :math:`\theta` itself. Only the
*relevant* landmarks matter: allowed class, seen from some pose (others never hold an
object). With :math:`v_c` a count of relevant landmarks of class :math:`c`, every landmark
of a set :math:`S` being empty has probability

.. math::
    A(v) = \mathbb{E}_\theta \prod_{c \in A_t} (1 - \theta_c)^{v_c}
         = \prod_{c \in A_t} M(v_c), \qquad
    M(v) = \mathbb{E}_{\theta \sim U(a,b)} (1 - \theta)^v
         = \frac{(1-a)^{v+1} - (1-b)^{v+1}}{(v+1)(b-a)}

(independent classes; :func:`prior_log_moments`). With :math:`m_c` the checked relevant
landmarks of class :math:`c`, :math:`k_{ic}` the unchecked ones seen from pose :math:`i`
and :math:`n_c` all of them, Bayes' rule over both the objects and :math:`\theta` gives
the exact posterior

.. math::
    P(i \text{ sees an instance} \mid \mathcal{C} \text{ empty}, \ge 1 \text{ instance})
      = \frac{A(m) - A(m + k_i)}{A(m) - A(n)}
      = \frac{1 - e^{S_i}}{1 - e^{R}}, \quad
    S_i = \sum_c \log\frac{M(m_c + k_{ic})}{M(m_c)}, \;
    R = \sum_c \log\frac{M(n_c)}{M(m_c)} .

Each failed landmark of class :math:`c` lowers the belief in :math:`\theta_c`, so it also
lowers every *other* landmark of that class (the exact oracle only drops the landmark
itself). The target choice carries no information on :math:`\theta_t` beyond "at least one
instance" (the other classes' presence is independent of it).

**Target-blind searcher** (``oracle_blind``, :func:`blind_scores`). It knows ``P`` but
not which target the episode asks for: it searches for the episode's target marginalised
over the env's target law. With :math:`p_{tl}` the probability that landmark :math:`l`
holds :math:`t`, :math:`E_t(S) = \prod_{l \in S} (1 - p_{tl})`, :math:`q_t = 1 - E_t(\text{all})`
and :math:`w_t = \mathbb{E}[1 / (1 + \sum_{s \ne t} X_s)]`, :math:`X_s \sim \mathrm{Bernoulli}(q_s)`
independent (:func:`blind_weights`), :math:`P(t \text{ chosen}, \text{objects of } t) =
w_t \, \mathbb{1}[\ge 1] \, P(\text{objects of } t)`, hence

.. math::
    P(i \text{ sees the target} \mid \mathcal{C} \text{ empty})
      = \frac{\sum_t w_t \, E_t(\mathcal{C}) \bigl(1 - E_t(\mathcal{N}(i) \setminus \mathcal{C})\bigr)}
             {\sum_t w_t \bigl(E_t(\mathcal{C}) - E_t(\text{all})\bigr)} .

Example:
    >>> import torch
    >>> log_m = prior_log_moments(3, 0.1, 0.9)
    >>> round(log_m.exp()[1].item(), 4)                    # E(1 - theta) = 0.5
    0.5
    >>> blind_weights(torch.tensor([[1.0, 1.0]])).tolist()  # both targets always present: 1/2 each
    [[0.5, 0.5]]
"""

from __future__ import annotations

import torch
from torch import Tensor

from keys_rl.world.spawn import oracle_prob

__all__ = ["blind_scores", "blind_weights", "prior_log_moments", "prior_scores"]

_TINY = 1e-300


def prior_log_moments(max_count: int, low: float, high: float) -> Tensor:
    r"""``[max_count + 1]`` float64: :math:`\log M(v) = \log \mathbb{E}_{\theta \sim U(low, high)} (1 - \theta)^v`.

    Args:
        max_count: the largest count ``v`` needed.
        low, high: the prior's range (``WorldConfig.spawn_low``, ``spawn_high``); ``low == high`` is a point mass.
    """
    v = torch.arange(max_count + 1, dtype=torch.float64)
    lo, hi = torch.tensor(1.0 - high, dtype=torch.float64), torch.tensor(1.0 - low, dtype=torch.float64)
    if high - low <= 0:
        return v * torch.log(hi)
    # log[(hi^(v+1) - lo^(v+1)) / ((v+1)(b-a))], stable for large v: hi^(v+1) (1 - (lo/hi)^(v+1))
    ratio = (lo / hi) ** (v + 1) if hi > 0 else torch.zeros_like(v)
    return (v + 1) * torch.log(hi) + torch.log1p(-ratio) - torch.log((v + 1) * (high - low))


def prior_scores(lm_src: Tensor, lm_dst: Tensor, lm_edge_mask: Tensor, node_class: Tensor, relevant: Tensor,
                 checked: Tensor, log_moments: Tensor, known: Tensor | None = None, instance_stays: float = 0.0) -> Tensor:
    """The prior searcher's exact posterior that each pose sees an instance (module docstring).

    Args:
        lm_src, lm_dst, lm_edge_mask: ``[n, E]`` packed (landmark, pose) visibility edges
            (:func:`keys_rl.envs.landmark_edges`).
        node_class: ``[n, N]`` class ids (landmarks of one class share one unknown ``theta``).
        relevant: ``[n, N]`` bool, the landmarks that may hold the target (allowed class, seen from a pose).
        checked: ``[n, N]`` bool, the landmarks seen from a visited pose (known empty).
        log_moments: :func:`prior_log_moments` up to at least ``N``.
        known: ``[n, N]`` bool, the known instances seen from a pose (landmarks of the target's class),
            each holding it with the known probability ``instance_stays``: a factor
            :math:`1 - s` per unchecked one in :math:`A` (no unknown :math:`\\theta`).

    Returns:
        ``[n, N]`` float64 in ``[0, 1]``: 0 on landmarks and on poses that see nothing unchecked.
    """
    n, N = node_class.shape
    C = int(node_class.max()) + 1 if node_class.numel() else 1
    cls = torch.where(relevant, node_class, 0)
    count_all = torch.zeros(n, C, dtype=torch.long, device=cls.device).scatter_add(1, cls, relevant.long())
    count_chk = torch.zeros_like(count_all).scatter_add(1, cls, (relevant & checked).long())
    lm = log_moments.to(cls.device)
    log_r = (lm[count_all] - lm[count_chk]).sum(-1)  # log P(every relevant landmark empty | checked ones empty)
    open_ = lm_edge_mask & (relevant & ~checked).gather(1, lm_src)
    edge_cls = node_class.gather(1, lm_src)
    # group the open edges by (pose, class): an edge of rank r in its group adds log M(m + r + 1) - log M(m + r)
    key = torch.where(open_, lm_dst * C + edge_cls, N * C)
    key, order = key.sort(dim=1, stable=True)
    o = open_.gather(1, order).long()
    before = o.cumsum(1) - o  # open edges before this one in the row
    start = torch.ones_like(open_)
    start[:, 1:] = key[:, 1:] != key[:, :-1]
    rank = before - torch.where(start, before, 0).cummax(1).values
    m = count_chk.gather(1, edge_cls.gather(1, order))
    v = (m + rank).clamp_max(len(lm) - 2)
    step = torch.where(o.bool(), lm[v + 1] - lm[v], 0.0)
    log_s = torch.zeros(n, N, dtype=torch.float64, device=cls.device).scatter_add(1, lm_dst.gather(1, order), step)
    if known is not None and instance_stays > 0 and bool(known.any()):
        log_r, log_s = _with_known(log_r, log_s, lm_src, lm_dst, lm_edge_mask, known & ~checked, instance_stays)
    return (0.0 - torch.expm1(log_s)) / (0.0 - torch.expm1(log_r)).clamp_min(_TINY)[:, None]


def _with_known(log_r: Tensor, log_s: Tensor, lm_src: Tensor, lm_dst: Tensor, lm_edge_mask: Tensor, open_known: Tensor,
                stays: float) -> tuple[Tensor, Tensor]:
    """:func:`prior_scores`' ``log R`` and ``log S_i`` with the factor :math:`(1 - s)^k` of ``k`` open known instances."""
    log_miss = torch.log1p(torch.tensor(-stays, dtype=torch.float64, device=log_r.device))  # -inf for s = 1
    count = open_known.sum(-1).double()
    per_pose = torch.zeros_like(log_s).scatter_add(1, lm_dst, (lm_edge_mask & open_known.gather(1, lm_src)).double())
    times = lambda k: torch.where(k > 0, k * log_miss, 0.0)  # noqa: E731 (0 * -inf would be nan)
    return log_r + times(count), log_s + times(per_pose)


def blind_weights(presence: Tensor) -> Tensor:
    r"""``[n, T]``: :math:`w_t = \mathbb{E}[1 / (1 + K_{-t})]`, :math:`K_{-t}` the number of other targets present.

    ``presence [n, T]``: each target's probability of at least one instance in the map
    (:func:`~keys_rl.world.spawn.presence_probs`). The target is uniform among the present
    classes, so :math:`P(t \text{ chosen}) = q_t w_t`. Exact, by the Poisson-binomial
    recursion (``O(T^3)`` per row).
    """
    n, T = presence.shape
    q = presence.double()[:, None, :].expand(n, T, T).clone()
    q.diagonal(dim1=1, dim2=2).zero_()  # leave target t out of its own count
    dist = torch.zeros(n, T, T + 1, dtype=torch.float64, device=presence.device)
    dist[..., 0] = 1.0
    for s in range(T):
        qs = q[..., s, None]
        dist = dist * (1 - qs) + torch.nn.functional.pad(dist[..., :-1], (1, 0)) * qs
    inv = 1.0 / torch.arange(1, T + 2, dtype=torch.float64, device=presence.device)
    return (dist * inv).sum(-1).to(presence.dtype)


def blind_scores(lm_log_miss: Tensor, weights: Tensor, lm_src: Tensor, lm_dst: Tensor, lm_edge_mask: Tensor,
                 checked: Tensor) -> Tensor:
    """The target-blind searcher's posterior that each pose sees the episode's target (module docstring).

    Args:
        lm_log_miss: ``[n, T, N]`` :math:`\\log(1 - p_{tl})` per target and node (0 on poses).
        weights: ``[n, T]`` :func:`blind_weights`.
        lm_src, lm_dst, lm_edge_mask: ``[n, E]`` packed (landmark, pose) visibility edges.
        checked: ``[n, N]`` bool, the landmarks known empty.

    Returns:
        ``[n, N]`` float in ``[0, 1]``.
    """
    T = lm_log_miss.shape[1]
    log_checked = (lm_log_miss * checked[:, None]).sum(-1)  # log E_t(C)
    log_all = lm_log_miss.sum(-1)
    src = lm_src[:, None].expand(-1, T, -1)
    open_ = (lm_edge_mask & ~checked.gather(1, lm_src))[:, None]
    per_target = oracle_prob(lm_log_miss.gather(2, src) * open_, lm_dst[:, None].expand(-1, T, -1),
                             lm_log_miss.shape[-1])  # [n, T, N]: 1 - E_t(N(i) \ C)
    w = weights * log_checked.exp()
    den = (weights * (log_checked.exp() - log_all.exp())).sum(-1, keepdim=True)
    return ((w[..., None] * per_target).sum(1) / den.clamp_min(1e-30)).clamp(0.0, 1.0)
