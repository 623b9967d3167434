r"""The log-probabilities and entropies of REINFORCE, the reference and the shortcuts that equal it.

At each of the ``M`` valid steps of a ``[B, T]`` rollout the loss needs
:math:`\log \pi_\theta(a_t \mid s_t)` of the stored action and the entropy
:math:`\mathcal{H}[\pi_\theta(\cdot \mid s_t)]`, with gradients. The **reference** runs the
actor at every valid step and asks its distribution:

    ``dist_log_prob_entropy(actor, per_step_params(actor, rollout, valid), action[valid], ...)``,

that is ``MaskedCategorical(logits, mask).log_prob(action)`` and ``.entropy()`` for the GCN
actor. The shortcuts give the same numbers up to float rounding:

* **episode-static parameters** (:func:`episode_params`, :func:`broadcast_params`): an
  actor whose logits depend only on what stays fixed within an episode (the GCN reads the
  map and the target; only the ``action_mask`` shrinks) needs its network once per episode,
  on the first step, and pairs those logits with every step's stored mask. When the
  collection pass kept the logits *with their autograd graph*
  (:class:`~keys_rl.nn.EpisodeParamsCache` with ``keep_graph=True``, under the current
  weights) they are used as they are and no forward pass runs at all;
* **fused masked softmax** (:func:`masked_log_prob_entropy`): the distribution's values
  from ``softmax`` / ``log_softmax`` of the masked logits, without building it;
* **per-episode normalisers** (:func:`episode_log_prob_entropy`): with episode-static
  logits every step's softmax differs only in its mask, so its normaliser and mean logit
  are two mask-vector products per step;
* **visit normalisers** (:func:`visit_log_prob_entropy`, ``compute=fastest``):
  where each step's mask is the first one less the episode's earlier actions (the env's
  ``mask_visited``), a step's normaliser is the first one less the weights of the nodes
  visited before it: no product over the masks, one check of them. Equal up to float
  rounding only (other sums), so the weights differ in the low bits from the default's.

Tests that show the equalities: ``tests/test_log_prob.py`` (each function against
``MaskedCategorical``), and at the loss level
``test_episode_static_gives_the_same_loss_and_gradient`` (``tests/test_objectives.py``),
``test_reinforce_log_prob_and_entropy_shortcut_equal_the_distribution_methods`` and
``test_logits_kept_from_collection_give_the_recomputed_loss_and_gradients_exactly`` (the
loss and its gradients against the per-step reference).

Example:
    >>> import torch
    >>> from torchrl.modules import MaskedCategorical
    >>> logits = torch.tensor([[0.5, 2.0, -1.0, 0.0]])
    >>> mask = torch.tensor([[[True, True, True, False], [True, False, True, False]]])  # [B, T, N]
    >>> action, valid = torch.tensor([[1, 2]]), torch.ones(1, 2, dtype=torch.bool)
    >>> lp, h = episode_log_prob_entropy(logits, mask, action, valid, entropy_grad=False)
    >>> dist = MaskedCategorical(logits=logits.expand(2, 4), mask=mask[0])
    >>> torch.allclose(lp, dist.log_prob(action[0])), torch.allclose(h, dist.entropy())
    (True, True)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential

from keys_rl.masks import UNDERFLOW, any_true, masked_exp, masked_sums, outside, rows_any
from keys_rl.nn import masked_categorical_keys, masked_probs

__all__ = ["NORMALISERS", "broadcast_params", "dist_log_prob_entropy", "episode_log_prob_entropy", "episode_params",
           "masked_log_prob_entropy", "per_step_params", "static_log_prob_entropy", "step_log_prob_entropy",
           "visit_log_prob_entropy"]

#: how the episode-static path computes the step normalisers: ``masks`` (each step's mask-vector products, the
#: default) or ``visits`` (the first step's less the visited nodes', where the masks allow it)
NORMALISERS = ("masks", "visits")
#: :func:`visit_log_prob_entropy` declines a step whose normaliser is below this share of its first step's: the
#: subtraction (in float64) would then keep fewer digits than float32's own sums
CANCELLATION = 1e-9

Actor = ProbabilisticTensorDictSequential


# ------------------------------------------------------------------ distribution parameters
def per_step_params(actor: Actor, tensordict: TensorDictBase, valid: torch.Tensor) -> TensorDictBase:
    """The reference: the actor's distribution parameters at each of the ``M`` valid steps, from its network.

    Shapes:
        - **tensordict:** ``[B, T]``; **valid:** ``[B, T]``
        - **output:** ``[M]``
    """
    return actor.get_dist_params(tensordict.select(*actor.in_keys, strict=False)[valid])


def episode_params(actor: Actor, tensordict: TensorDictBase, given: TensorDictBase | None = None
                   ) -> tuple[TensorDictBase, list]:
    """``(params, static)``: each episode's distribution parameters ``[B]`` and the keys that are episode-static.

    The episode-static keys are the actor's ``dist_params_keys`` its network writes (the
    logits), not those it reads from the rollout (the mask). Their values are, in order:
    ``given`` (checked to hold them for every row); the rollout's first step if it stores
    them with gradients (kept by :class:`~keys_rl.nn.EpisodeParamsCache` with
    ``keep_graph=True``); else the network on each episode's first step. Paired with each
    step's mask (:func:`broadcast_params`) they give the distribution of
    :func:`per_step_params` at every step, for an actor whose logits stay fixed within an
    episode on the nodes its mask allows.

    Args:
        actor: the probabilistic actor.
        tensordict: the ``[B, T]`` rollout.
        given: the ``[B]`` parameters computed with gradients by the current weights, or None.
    """
    # select, then index: indexing the whole rollout would copy every entry's first step
    first = tensordict.select(*actor.in_keys, strict=False)[:, 0]
    static = [k for k in actor.dist_params_keys if k not in first.keys(True)]
    if given is not None:
        missing = [k for k in static if k not in given.keys(True)]
        if missing or given.batch_size != tensordict.batch_size[:1]:
            raise ValueError(f"ReinforceLoss: episode_params must hold {static} with batch size "
                             f"{list(tensordict.batch_size[:1])}; got {list(given.keys(True))} of "
                             f"{list(given.batch_size)}.")
        return given, static
    stored = tensordict.select(*static, strict=False)[:, 0]
    if len(stored.keys(True, True)) == len(static) and all(v.requires_grad for v in stored.values(True, True)):
        return stored, static  # computed with gradients while collecting (EpisodeParamsCache(keep_graph=True))
    return actor.get_dist_params(first.copy()), static


def broadcast_params(actor: Actor, tensordict: TensorDictBase, valid: torch.Tensor,
                     episode: tuple[TensorDictBase, list]) -> TensorDictBase:
    """The parameters at the ``M`` valid steps: each episode's static ones (:func:`episode_params`), the step's others.

    The same distributions as :func:`per_step_params` for an actor whose ``static``
    parameters stay fixed within an episode where the step's mask allows (the GCN computes
    logits only there and writes 0 elsewhere, so the logits themselves differ outside it).
    """
    params, static = episode
    steps = tensordict.select(*(k for k in actor.dist_params_keys if k not in static), strict=False)[valid]
    row = valid.nonzero()[:, 0]
    for key in static:
        steps.set(key, params.get(key)[row])
    return steps


# ------------------------------------------------------------------ log-probabilities and entropies
def dist_log_prob_entropy(actor: Actor, params: TensorDictBase, action: torch.Tensor, entropy_grad: bool
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference: ``(log_prob, entropy)`` from the distribution the actor builds from ``params``.

    ``entropy_grad``: whether the entropy is differentiated (only for an entropy bonus).
    """
    dist = actor.build_dist_from_params(params)
    log_prob = dist.log_prob(action)
    with torch.set_grad_enabled(entropy_grad):
        return log_prob, dist.entropy()


def masked_log_prob_entropy(logits: torch.Tensor, mask: torch.Tensor, action: torch.Tensor, entropy_grad: bool
                            ) -> tuple[torch.Tensor, torch.Tensor]:
    r"""``MaskedCategorical(logits, mask=mask)``'s ``log_prob(action)`` and ``entropy()``, from a fused softmax.

    The values of the distribution's methods up to float rounding, from
    :func:`~keys_rl.nn.masked_probs` (without the distribution's ``logsumexp``). The
    entropy is :math:`\log Z - \mathbb{E}_p[x]` with :math:`\log Z = x_a - \log p_a`, which
    never multiplies the ``-inf`` log-probabilities outside the mask.

    Shapes:
        - **logits**, **mask:** ``[M, N]``; **action:** ``[M]``
        - **output:** two ``[M]`` tensors

    Example:
        >>> from torchrl.modules import MaskedCategorical
        >>> logits, mask = torch.tensor([[1.0, 2.0, 0.5]]), torch.tensor([[True, False, True]])
        >>> lp, h = masked_log_prob_entropy(logits, mask, torch.tensor([2]), entropy_grad=False)
        >>> dist = MaskedCategorical(logits=logits, mask=mask)
        >>> torch.allclose(lp, dist.log_prob(torch.tensor([2]))), torch.allclose(h, dist.entropy())
        (True, True)
    """
    p, log_p = masked_probs(logits, mask)  # 0 and -inf outside the mask
    a = action[..., None].long()
    log_prob = log_p.gather(-1, a).squeeze(-1)
    with torch.set_grad_enabled(entropy_grad):
        entropy = logits.gather(-1, a).squeeze(-1) - log_prob - (p * logits).sum(-1)
    return log_prob, entropy


def step_log_prob_entropy(actor: Actor, params: TensorDictBase, action: torch.Tensor, entropy_grad: bool
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """``(log_prob, entropy)`` ``[M]`` at ``M`` steps' ``params``: the fused softmax where it applies, else the reference.

    The fused :func:`masked_log_prob_entropy` applies to an actor sampling a
    ``MaskedCategorical`` from logits and a dense boolean mask of their shape (the GCN
    actor); any other distribution goes through :func:`dist_log_prob_entropy`.
    """
    keys = masked_categorical_keys(actor)
    logits, mask = (params.get(keys[0], None), params.get(keys[1], None)) if keys else (None, None)
    if logits is None or mask is None or mask.dtype != torch.bool or mask.shape != logits.shape:
        return dist_log_prob_entropy(actor, params, action, entropy_grad)
    return masked_log_prob_entropy(logits, mask, action, entropy_grad)


def episode_log_prob_entropy(logits: torch.Tensor, mask: torch.Tensor, action: torch.Tensor, valid: torch.Tensor,
                             entropy_grad: bool, normalisers: str = "masks") -> tuple[torch.Tensor, torch.Tensor] | None:
    r"""The masked softmax's ``(log_prob, entropy)`` at the valid steps from each episode's logits, or None.

    With episode-static logits :math:`x` the step normaliser is
    :math:`Z_t = \sum_n m_{tn} w_n` with :math:`w = e^{x - \max x}` on the first step's mask,
    and :math:`\sum_n p_{tn} x_n = \sum_n m_{tn} w_n x_n / Z_t`: two mask-vector products
    per step (one pass over the masks) instead of a masked softmax over every valid step's
    ``[N]`` row. The values of :func:`masked_log_prob_entropy` on the broadcast logits up to
    float rounding. None (use the per-step path) when a step's mask leaves the first
    mask's support or a normaliser underflows. ``normalisers="visits"`` tries
    :func:`visit_log_prob_entropy` first.

    Shapes:
        - **logits:** ``[B, N]``; **mask:** ``[B, T, N]`` (bool); **action**, **valid:** ``[B, T]``
        - **output:** two ``[M]`` tensors (``M`` valid steps)
    """
    if mask.dtype != torch.bool or mask.ndim != 3 or logits.shape != mask[:, 0].shape:
        return None
    if normalisers == "visits":
        out = visit_log_prob_entropy(logits, mask, action, valid, entropy_grad)
        if out is not None:
            return out
    first = mask[:, 0]
    if bool(any_true(outside(mask, first[:, None]))):
        return None
    w, top = masked_exp(logits, first)  # [B, N]: exp(x) on the first mask, 0 elsewhere
    x = logits - top
    sums = masked_sums(mask, torch.stack([w, w * x], -1))[valid]  # [M, 2]: Z_t and sum_n m_tn w_n x_n
    Z = sums[:, 0]
    if bool((Z < UNDERFLOW).any()):
        return None
    log_z = Z.log()
    log_prob = x.gather(-1, action.long())[valid] - log_z
    with torch.set_grad_enabled(entropy_grad):
        entropy = log_z - sums[:, 1] / Z
    return log_prob, entropy


def visit_log_prob_entropy(logits: torch.Tensor, mask: torch.Tensor, action: torch.Tensor, valid: torch.Tensor,
                           entropy_grad: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
    r""":func:`episode_log_prob_entropy`'s values where each step's mask is the first less the earlier actions, or None.

    With :math:`m_t = m_0 \setminus \{a_0, \dots, a_{t-1}\}` (an env that masks visited nodes)
    the step normaliser is :math:`Z_t = Z_0 - \sum_{s<t} w_{a_s}` and likewise
    :math:`\sum_n m_{tn} w_n x_n`: sums over the first mask and gathers at the actions, in
    float64 (:class:`_VisitSums`, whose backward pass gives each node its derivative without
    cancellation), instead of two mask-vector products per step. The masks are checked, not
    assumed: at every valid step the action is allowed and no earlier one is, and every
    step's mask with the earlier actions added back is the first mask (steps past an
    episode's end repeat its last step, as :func:`~keys_rl.envs.rollout.rollout_episodes` and
    TorchRL's rollout store them). Rows where that fails, or where a normaliser falls below
    :data:`CANCELLATION` of the first one (or underflows), get :func:`episode_log_prob_entropy`'s
    products, row by row, so a row's values never depend on the other rows (an agent of a
    stack = its single run); None where those decline. Equal to the products up to float
    rounding.

    Shapes: as :func:`episode_log_prob_entropy`.

    Example:
        >>> logits = torch.tensor([[0.5, 2.0, -1.0, 0.0]])
        >>> mask = torch.tensor([[[True, True, True, False], [True, False, True, False]]])
        >>> action, valid = torch.tensor([[1, 2]]), torch.ones(1, 2, dtype=torch.bool)
        >>> lp, h = visit_log_prob_entropy(logits, mask, action, valid, entropy_grad=False)
        >>> ref = episode_log_prob_entropy(logits, mask, action, valid, entropy_grad=False)
        >>> torch.allclose(lp, ref[0]), torch.allclose(h, ref[1])
        (True, True)
    """
    if mask.dtype != torch.bool or mask.ndim != 3 or logits.shape != mask[:, 0].shape or mask.shape[1] < 1:
        return None
    B, T, N = mask.shape
    a, first = action.long(), mask[:, 0]
    w, top = masked_exp(logits, first)  # [B, N]: exp(x) on the first mask, 0 elsewhere
    x = logits - top
    # Z_t and sum_n m_tn w_n x_n: the first step's sums less the actions' terms before t, in float64
    Z, S = (_VisitSums.apply(v, first, a) for v in (w, w * x))  # [B, T]
    with torch.no_grad():
        small = (Z < UNDERFLOW) | (Z < CANCELLATION * Z[:, :1])  # at t = 0: the first step's sum
        bad = _not_less_visited(mask, first, a, valid) | rows_any(small & valid)  # [B]: rows for the products
    keep = valid & ~bad[:, None]
    Z, S = torch.where(keep, Z, 1.0)[valid], torch.where(keep, S, 0.0)[valid]  # placeholders in the other rows
    log_z = Z.log()
    log_prob = x.gather(-1, a)[valid] - log_z.to(x.dtype)
    with torch.set_grad_enabled(entropy_grad):
        entropy = (log_z - S / Z).to(x.dtype)
    if bool(bad.any()):  # those rows by their masks' products (their values here are placeholders)
        rows = bad.nonzero().squeeze(-1)
        part = episode_log_prob_entropy(logits[rows], mask[rows], action[rows], valid[rows], entropy_grad)
        if part is None:
            return None
        steps = bad[:, None].expand(B, T)[valid]  # [M]: the valid steps of those rows, in the same order
        log_prob, entropy = log_prob.masked_scatter(steps, part[0]), entropy.masked_scatter(steps, part[1])
    return log_prob, entropy


def _not_less_visited(mask: torch.Tensor, first: torch.Tensor, action: torch.Tensor, valid: torch.Tensor
                      ) -> torch.Tensor:
    """``[B]``: the rows whose step masks ``[B, T, N]`` are not the ``first`` less each step's earlier ``action``s.

    Checked at the ``valid`` steps: the step's action is allowed and no earlier one is (so they are distinct); and at
    every step: the mask with the earlier actions put back is the first mask.
    """
    B, T, N = mask.shape
    seen = mask.gather(2, action[:, None, :].expand(B, T, T))  # [b, t, s]: step t's mask allows a_s
    upto = torch.ones(T, T, dtype=torch.bool, device=mask.device).tril()
    wrong = ((seen ^ torch.eye(T, dtype=torch.bool, device=mask.device)) & upto).view(torch.uint8).amax(-1) > 0
    back = mask.clone()
    s, t = torch.triu_indices(T, T, 1, device=mask.device)  # the pairs s < t
    back[torch.arange(B, device=mask.device)[:, None], t, action[:, s]] = True
    differs = (back.view(torch.uint8) ^ first.view(torch.uint8)[:, None]).view(B, -1).amax(-1) > 0
    return rows_any(wrong & valid) | differs


class _VisitSums(torch.autograd.Function):
    r"""``[B, T]`` float64: :math:`\sum_n m_{tn} v_n` of ``values [B, N]`` for the masks
    :math:`m_t` = ``first [B, N]`` less the nodes ``action [B, T]`` chose before step ``t``.

    The forward pass subtracts the chosen nodes' values from the row sum. The backward pass
    gives each node its derivative directly: :math:`\sum_t g_t` for a node that stays in
    every mask, :math:`\sum_{t \le s} g_t` for the node chosen at step ``s``, 0 off the
    first mask. Autograd through the subtraction would add :math:`\sum_t g_t` and subtract
    :math:`\sum_{t > s} g_t`: the terms :math:`g_t \propto 1 / Z_t` of a nearly spent
    normaliser are huge, and their difference would lose the small ones in float32.
    """

    @staticmethod
    def forward(ctx, values: torch.Tensor, first: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(first, action)
        ctx.dtype = values.dtype
        chosen = values.gather(1, action).double()
        before = torch.nn.functional.pad(chosen.cumsum(1)[:, :-1], (1, 0))  # chosen before t
        return values.sum(-1, keepdim=True, dtype=torch.float64) - before

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        first, action = ctx.saved_tensors
        g = grad.double()
        out = first.view(torch.uint8) * g.sum(1, keepdim=True).to(ctx.dtype)
        # the node chosen at step s is in the masks of steps 0 .. s (steps past an episode's end repeat its last
        # action, with no gradient: the same value at each of its positions)
        return out.scatter_(1, action, g.cumsum(1).to(ctx.dtype)), None, None


def static_log_prob_entropy(actor: Actor, tensordict: TensorDictBase, valid: torch.Tensor, action: torch.Tensor,
                            episode: tuple[TensorDictBase, list], entropy_grad: bool, normalisers: str = "masks"
                            ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """:func:`episode_log_prob_entropy` for an actor's episode-static logits and the rollout's masks, or None.

    None where it does not apply: the actor does not sample a ``MaskedCategorical`` from
    its logits and mask, the logits are not episode-static, or the shortcut declines.

    Args:
        actor: the probabilistic actor.
        tensordict: the ``[B, T]`` rollout (its masks).
        valid: ``[B, T]`` the valid steps.
        action: ``[B, T]`` the stored actions.
        episode: :func:`episode_params`' result.
        entropy_grad: whether the entropy is differentiated.
        normalisers: one of :data:`NORMALISERS`.
    """
    keys = masked_categorical_keys(actor)
    if keys is None:
        return None
    logits_key, mask_key = keys
    params, static = episode
    logits, mask = params.get(logits_key, None), tensordict.get(mask_key, None)
    if logits is None or mask is None or logits_key not in static:
        return None
    return episode_log_prob_entropy(logits, mask, action, valid, entropy_grad, normalisers)
