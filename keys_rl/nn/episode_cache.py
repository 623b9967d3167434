"""Collection-time reuse of the policy's distribution parameters: the network once per episode.

:class:`EpisodeParamsCache` wraps an actor from :func:`~keys_rl.nn.actor.make_actor`; it
samples from the same distribution as the actor (the same actions from the same uniform
numbers), with the logits of each episode's first step.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, ProbabilisticTensorDictSequential, TensorDictModuleBase, interaction_type

from keys_rl import keys as K
from keys_rl.envs.checks import LAYOUT_KEYS
from keys_rl.masks import UNDERFLOW, any_true, host_reads_are_cheap, masked_exp, outside, rows_any, support_width
from keys_rl.nn.distributions import InverseCDFMaskedCategorical, _draw_from_cdf, masked_categorical_keys, masked_probs

__all__ = ["EpisodeParamsCache", "PLAYING_SHARE"]

#: the fast sampler draws only the rows in play (TorchRL's ``"_step"``) when they are at most this share of the batch
PLAYING_SHARE = 0.5

_WAVES_BROKEN = ("EpisodeParamsCache(waves=True): a call after reset_cache() must start every row's episode "
                 "(goal_count 0), and later calls must start none; call reset_cache() before each env.reset(), or "
                 "use waves=False for partial resets.")


class EpisodeParamsCache(TensorDictModuleBase):
    """Acts like ``actor`` but runs its network once per episode, reusing the logits at later steps.

    Valid for actors whose distribution parameters depend only on inputs that stay fixed
    during an episode — :class:`~keys_rl.nn.GCNPolicyNet` reads the map and the target,
    which the env never changes within an episode, and the shrinking ``action_mask`` only
    removes nodes. Each call recomputes the parameters of the rows that start an episode
    (``goal_count == 0``) and samples every row from its cached parameters and its
    *current* mask, so the actions have exactly the plain actor's distribution. This is
    the collection-side twin of ``ReinforceLoss(episode_static=True)``.

    The cache is state: use one instance per env, call it on consecutive steps of that
    env (as :meth:`~torchrl.envs.EnvBase.rollout` does), and start with a reset.

    Args:
        actor: a probabilistic actor from :func:`~keys_rl.nn.make_actor`.
        step_key: the per-row step counter written by the env.
        waves: every call is either the first after :meth:`reset_cache` and starts every
            row's episode (a wave), or continues them (no row starts one); checked with
            ``torch._assert_async``, so the cache never reads the step counter on the host
            (no wait for an accelerator). Default False: any mix of fresh and continuing
            rows, found by host reads (as with a Collector's partial resets).
        keep_graph: compute the parameters of a wave of fresh episodes (every row at step
            0) with gradients, even under ``torch.no_grad()``, and keep them in
            :attr:`graph_params`; the rows still sample from detached copies. Handing them
            to :class:`~keys_rl.objectives.ReinforceLoss` (as the rollout's ``logits``)
            saves the loss its own forward pass: the same network on the same inputs, so
            the same values and gradients.

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.nn import build_actor
        >>> from keys_rl.world import Ontology
        >>> env = SemanticMapEnv(batch_size=4, seed=0)
        >>> actor = build_actor({"name": "gcn"}, None, Ontology.load("paper"))  # the fast network, as training uses
        >>> env.rollout(10, EpisodeParamsCache(actor), break_when_all_done=True)["action"].shape[0]
        4
    """

    def __init__(self, actor: ProbabilisticTensorDictSequential, step_key=K.GOAL_COUNT, keep_graph: bool = False,
                 fast_sample: bool = True, waves: bool = False):
        super().__init__()
        self.actor, self.step_key, self.keep_graph = actor, step_key, bool(keep_graph)
        self.waves = bool(waves)
        self.fast_sample = bool(fast_sample)
        self.in_keys = list(dict.fromkeys([*actor.in_keys, step_key]))
        # what the actor reads, and the maps: an actor with a MapBank in front (compact observations) lists map_id
        # instead, and reads the maps of full observations as they are
        self._reads = list(dict.fromkeys([*actor.in_keys, *LAYOUT_KEYS]))
        self.out_keys = list(actor.out_keys)
        self._params: TensorDictBase | None = None
        self._weights: tuple | None = None  # the fast sampler's (weights, their support, their width), see _sample
        self._sampler: tuple | bool | None = None  # (sampling module, (logits key, mask key)), or False: not ours
        #: with ``keep_graph``: the last wave's parameters, attached to the autograd graph
        self.graph_params: TensorDictBase | None = None

    def reset_cache(self) -> None:
        """Forgets the cached parameters (the next call must see only fresh episodes)."""
        self._params = None
        self._weights = None
        self.graph_params = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        fresh = tensordict.get(self.step_key).reshape(tensordict.shape) == 0
        cache = self._params
        if self.waves:
            wave = cache is None or cache.shape != tensordict.shape
            torch._assert_async(fresh.all() if wave else ~fresh.any(), _WAVES_BROKEN)
        else:
            all_fresh = bool(fresh.all())
            wave = cache is None or cache.shape != tensordict.shape or all_fresh
            if wave and not all_fresh:
                raise RuntimeError("EpisodeParamsCache was called mid-episode without cached parameters; "
                                   "start from env.reset() (or call reset_cache() and reset the env).")
        if wave:
            with torch.set_grad_enabled(self.keep_graph or torch.is_grad_enabled()):
                cache = self.actor.get_dist_params(tensordict.select(*self._reads, strict=False).copy())
            cache = cache.exclude(*tensordict.keys(True, True))
            if self.keep_graph:
                self.graph_params = cache
                cache = cache.detach()
        elif not self.waves and fresh.any():
            self.graph_params = None  # only whole waves of fresh episodes are kept
            rows = fresh.nonzero().squeeze(-1)
            part = self.actor.get_dist_params(tensordict[rows].select(*self._reads, strict=False))
            cache = cache.clone(False)
            for key in cache.keys(True, True):
                cache.set(key, cache.get(key).index_put((rows,), part.get(key)))
        if cache is not self._params:
            self._weights = None
        self._params = cache
        tensordict.update(cache)
        if self.fast_sample and self._sample(tensordict):
            return tensordict
        return self.actor[-1](tensordict)

    def _sample(self, tensordict: TensorDictBase) -> bool:
        """The actor's sampling step for :class:`InverseCDFMaskedCategorical`, without building the distribution.

        Writes what the actor's last module writes (``action`` and its log-probability),
        drawn from the same law: ``exp(logits - max)`` cached per episode times the current
        mask (the masked softmax up to float rounding; :func:`masked_probs` exactly for rows
        whose mask leaves the first one or whose weights underflow), the draw from
        :func:`inverse_cdf_sample`. Returns False (nothing done) for other distributions,
        sparse masks or non-random exploration.

        On CPU the per-step work covers only the columns up to the last one the episode's
        first mask allows in any row (the pose nodes, which come first: 1000 of the paper
        maps' 1500 slots): the cumulative sum of a prefix is that of the whole row there,
        so the draws are the same. When TorchRL's ``"_step"`` (the rows a rollout still plays)
        marks at most :data:`PLAYING_SHARE` of the rows, only those are drawn, each from its
        number of the step's uniform draw for the whole batch: the same draws and random
        streams as sampling every row. The rows out of play get action 0 and
        log-probability 0; TorchRL's rollout keeps their last step instead, and the env
        steps only the rows in play.
        """
        if self._sampler is None:  # the actor's sampling module and its keys, looked up once
            mod = self.actor[-1]
            keys = masked_categorical_keys(self.actor, InverseCDFMaskedCategorical)
            self._sampler = (mod, keys) if keys is not None and len(mod.out_keys) <= 2 else False
        if self._sampler is False:
            return False
        mod, keys = self._sampler
        if (interaction_type() or mod.default_interaction_type) != InteractionType.RANDOM:
            return False
        logits, mask = tensordict.get(keys[0]), tensordict.get(keys[1])
        if mask.dtype != torch.bool or mask.shape != logits.shape:
            return False
        shape, N = logits.shape[:-1], logits.shape[-1]
        logits, mask = logits.detach().reshape(-1, N), mask.reshape(-1, N)
        cheap = host_reads_are_cheap(mask)
        if self._weights is None or self._weights[1].shape != mask.shape:
            # once per episode: unnormalised probabilities exp(logits - max) on the first mask (their support),
            # kept up to the support's last column (on CPU: one host sync per episode)
            weights = masked_exp(logits, mask)[0]
            width = support_width(mask) if cheap else N
            self._weights = (weights[:, :width].contiguous() if width < N else weights, mask, width)
        weights, support, width = self._weights
        uniform = (mod.distribution_kwargs or {}).get("uniform")
        rows = _rows_in_play(tensordict, mask.shape[0]) if cheap else None
        if rows is not None:  # only the rows still playing: their draws are those of the whole batch's step
            R = mask.shape[0]
            u = (torch.rand(R, 1, dtype=logits.dtype, device=logits.device) if uniform is None
                 else uniform(R, logits.dtype, logits.device))
            mask, weights, support = mask[rows], weights[rows], support[rows]
            uniform = lambda n, dtype, device, u=u[rows]: u  # noqa: E731  (the step's numbers of the rows in play)
        action, log_prob = _draw(logits, rows, mask, weights, support, width, cheap, uniform, mod.return_log_prob)
        if rows is not None:  # the rows out of play get action 0 and log-probability 0, which TorchRL discards
            action = action.new_zeros(shape.numel()).index_put_((rows,), action)
            if log_prob is not None:
                log_prob = log_prob.new_zeros(shape.numel(), 1).index_put_((rows,), log_prob)
        tensordict.set(mod.out_keys[0], action.reshape(shape))
        if log_prob is not None:
            tensordict.set(mod.log_prob_key, log_prob.reshape(shape))
        return True


def _rows_in_play(tensordict: TensorDictBase, rows: int) -> torch.Tensor | None:
    """The indices of the rows that TorchRL's ``"_step"`` marks as playing, when they are at most
    :data:`PLAYING_SHARE` of the ``rows``; else None (every row is sampled). A host read: CPU only."""
    played = tensordict.get("_step", None)
    if played is None or played.numel() != rows:
        return None
    played = played.reshape(-1)
    return played.nonzero().squeeze(-1) if int(played.sum()) <= PLAYING_SHARE * rows else None


def _draw(logits, rows, mask, weights, support, width: int, cheap: bool, uniform, with_log_prob: bool):
    """``(action [R], log-probability [R, 1] or None)``: one draw per row of ``mask [R, N]`` from its episode's
    ``weights [R, width]`` (on their first mask ``support``), see :meth:`EpisodeParamsCache._sample`; ``logits``
    are those of the batch, of which these are the ``rows`` (None: all)."""
    N = mask.shape[-1]
    # each step: the weights on the current mask (float x uint8, see keys_rl.masks); the softmax's law up to
    # float rounding
    probs = weights * (mask[:, :width] if width < N else mask).view(torch.uint8)
    # the row totals are the cumulative sums' last column: the same for any width past the row's last node, so
    # a row's log-probability does not depend on the other rows (an agent of a stack = its single run)
    cdf = probs.cumsum(-1) if cheap else None
    # on CPU one check for the whole batch (a host sync), the rows only when it fails; on an accelerator every
    # step takes the (sync-free) row-wise path
    if cdf is None or bool(cdf[:, -1].amin() < UNDERFLOW) or bool(any_true(outside(mask, support))):
        # a mask outside the first one, or all its weights underflow: those rows get the exact softmax (every
        # column: a mask outside the support may allow columns past its width; the other rows have 0 there)
        total = probs.sum(-1, keepdim=True) if cdf is None else cdf[:, -1:]
        if width < N:
            probs = torch.nn.functional.pad(probs, (0, N - width))
        redo = (total < UNDERFLOW).squeeze(-1) | rows_any(outside(mask, support))
        exact = masked_probs(logits if rows is None else logits[rows], mask, log=False)[0]
        probs = torch.where(redo[:, None], exact, probs)
        cdf = probs.cumsum(-1)
    total = cdf[:, -1:]
    action = _draw_from_cdf(cdf, uniform)
    log_prob = probs.gather(-1, action[:, None]).log() - total.log() if with_log_prob else None
    return action, log_prob
