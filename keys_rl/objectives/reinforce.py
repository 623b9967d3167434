r"""REINFORCE, the paper's training objective ("Training the Graph Convolutional Policy Network").

:class:`ReinforceLoss` is a TorchRL ``LossModule`` over a ``[B, T]`` rollout of whole
episodes: returns (:mod:`keys_rl.objectives.returns`) -> baseline -> advantage ->
log-probabilities (:mod:`keys_rl.objectives.log_prob`) -> loss and entropy bonus.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from keys_rl import keys as K
from keys_rl.errors import ConfigError, KeysRLError, check_int
from keys_rl.objectives.log_prob import (NORMALISERS, broadcast_params, episode_params, per_step_params,
                                         static_log_prob_entropy, step_log_prob_entropy)
from keys_rl.objectives.returns import reward_to_go, valid_steps
from keys_rl.objectives.trajectories import check_episode_rows, split_episodes

__all__ = ["ADVANTAGE_BASELINES", "ReinforceLoss"]

#: the baselines :class:`ReinforceLoss` subtracts from the returns (not the policies of :mod:`keys_rl.baselines`)
ADVANTAGE_BASELINES = ("none", "batch_mean")


class ReinforceLoss(LossModule):
    r"""REINFORCE with reward-to-go, an optional baseline and an optional entropy bonus.

    On a batch of ``B`` episodes stored as a rollout ``[B, T]`` (row ``b`` holds one
    episode from its first step; the steps after its first ``done`` are padding and carry
    no weight; a TorchRL collector's batch, whose rows hold several episodes or start
    mid-episode, is first cut into such rows: see *Collector batches* below), with the
    reward-to-go :math:`G_{b,t} = \sum_{k \ge t} \gamma^{k-t} r_{b,k}`
    and a baseline :math:`\beta_{b,t}`,

    .. math::

        \mathcal{L}_{\mathrm{objective}} = -\frac{1}{B} \sum_{b=1}^{B} \sum_{t \in \mathrm{valid}(b)}
            (G_{b,t} - \beta_{b,t}) \log \pi_\theta(a_{b,t} \mid s_{b,t}),

    an unbiased estimate of :math:`-\nabla_\theta \mathbb{E}[G_0]` for the baselines of
    :data:`ADVANTAGE_BASELINES` (each is independent of the episode's own actions):

    * ``"none"``: :math:`\beta = 0` (plain REINFORCE, the paper);
    * ``"batch_mean"``: leave-one-out mean of :math:`G_{\cdot,t}` over the *other* episodes
      of the batch that are still running at step ``t`` (0 if there is none).

    The entropy bonus is
    :math:`\mathcal{L}_{\mathrm{entropy}} = -\frac{c}{B}\sum_{b,t} \mathcal{H}[\pi_\theta(\cdot \mid s_{b,t})]`.
    The log-probabilities are recomputed by the actor from the stored observations and the
    stored ``action_mask`` (not read from ``action_log_prob``), so the loss is exact whatever
    the data went through.

    Args:
        actor_network: a probabilistic actor (e.g. :func:`keys_rl.nn.make_actor`)
            whose ``get_dist`` rebuilds the action distribution from observations.

    Keyword Args:
        gamma: discount :math:`\gamma` of the reward-to-go (1.0: undiscounted).
        baseline: one of :data:`ADVANTAGE_BASELINES`.
        entropy_coeff: weight :math:`c` of the entropy bonus; 0 disables ``loss_entropy``.
        episode_static: the actor's distribution parameters (the logits, not the mask)
            stay the same within an episode, so they are computed once per episode from
            its first observation and combined with every step's stored mask
            (:func:`~keys_rl.objectives.log_prob.episode_params`). Exact for
            :class:`~keys_rl.nn.GCNPolicyNet` (it reads the map and the target, which
            do not change within an episode); leave it False for actors that read
            step-dependent inputs. If the rollout's first step already holds those
            parameters *with gradients* (collected by :class:`~keys_rl.nn.EpisodeParamsCache`
            with ``keep_graph=True`` and the current weights), they are used as they are and
            the loss runs no forward pass; so are the ``episode_params`` handed to
            :meth:`forward`.
        normalisers: with ``episode_static``, how the step normalisers are summed, one of
            :data:`~keys_rl.objectives.log_prob.NORMALISERS`: ``"masks"`` (default) over each
            step's mask; ``"visits"`` as the first step's less the visited nodes' weights
            where the masks are the first less the earlier actions (checked; else
            ``"masks"``): fewer passes over the masks, the same values up to float rounding.
        groups: the rollout's rows are ``groups`` independent agents of ``B / groups``
            rows each, agent after agent (a stack, :mod:`keys_rl.envs.stack`). Baselines are
            computed within each agent's rows, each agent's objective is normalised by its
            own row count, ``loss_objective`` is the sum of the agents' objectives (so each
            agent's parameters get exactly its own gradient), and the logged statistics
            become ``[groups]`` vectors, with ``group_loss`` (each agent's own loss, logged only)
            beside them.

    Collector batches: a batch holding ``("collector", "traj_ids")`` (what every TorchRL
    collector writes) is split into episodes by
    :func:`~keys_rl.objectives.trajectories.split_episodes`: every frame of every episode
    that starts in the batch and ends with ``done`` is used (``B`` above is then their
    number ``E``: the objective and ``batch_mean`` average over episodes, not rows); the
    frames of the others (the unfinished end of a row, the end of an episode begun in an
    earlier batch) are dropped and counted in ``frames_dropped``. A batch without them must
    hold whole-episode rows, and is refused where it shows otherwise
    (:func:`~keys_rl.objectives.trajectories.check_episode_rows`). A replay buffer's flat
    sample ``[M]`` has no rows of consecutive steps: store each collected ``[B, T]`` batch as
    one item (``rb.add(batch)``) and pass ``rb.sample(k).reshape(-1, T)``.

    Input keys (rename with :meth:`set_keys`): ``action``, ``("next", "reward")``,
    ``("next", "done")``, the actor's ``in_keys`` (observations and ``action_mask``) and, to
    find episodes, ``("collector", "traj_ids")``, ``is_init`` and ``goal_count`` where present.

    Returns:
        a TensorDict with ``loss_objective``, ``loss_entropy`` (if ``entropy_coeff > 0``)
        and, for logging, ``entropy``, ``return`` (mean :math:`G_0`) and ``baseline``
        (mean :math:`\beta` over valid steps), all scalars, and ``episodes`` (the
        episodes used) and ``frames_dropped`` (the frames of a collector batch in none of
        them; 0 for whole-episode rows), two int64 scalars.

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.nn import GCNPolicyNet, make_actor
        >>> from keys_rl.world import class_vectors
        >>> env = SemanticMapEnv(batch_size=4, seed=0, world={"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15})
        >>> actor = make_actor(GCNPolicyNet(class_vectors(env.ontology.classes)))
        >>> loss = ReinforceLoss(actor, gamma=0.9, baseline="batch_mean", entropy_coeff=0.01)
        >>> out = loss(env.rollout(10, actor, break_when_all_done=True))
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_entropy', 'loss_objective']
        >>> (out["loss_objective"] + out["loss_entropy"]).backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys of :class:`ReinforceLoss` (change with ``set_keys``).

        Attributes:
            action: the stored action. Defaults to ``"action"``.
            reward: the reward, read under ``"next"``. Defaults to ``"reward"``.
            done: the done flag, read under ``"next"``. Defaults to ``"done"``.
            traj_ids: a collector's trajectory ids: the batch holds several episodes per
                row. Defaults to ``("collector", "traj_ids")``.
            is_init: TorchRL's ``InitTracker`` flag of an episode's first step. Defaults
                to ``"is_init"``.
            goal_count: the env's goal counter, 0 at an episode's first step (read where
                ``is_init`` is absent). Defaults to ``"goal_count"``.
        """

        action: NestedKey = K.ACTION
        reward: NestedKey = K.REWARD
        done: NestedKey = K.DONE
        traj_ids: NestedKey = K.TRAJ_IDS
        is_init: NestedKey = K.IS_INIT
        goal_count: NestedKey = K.GOAL_COUNT

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    actor_network: ProbabilisticTensorDictSequential

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        *,
        gamma: float = 1.0,
        baseline: str = "none",
        entropy_coeff: float = 0.0,
        episode_static: bool = False,
        groups: int = 1,
        normalisers: str = "masks",
    ):
        if baseline not in ADVANTAGE_BASELINES:
            removed = " (running_mean was removed in issue #31, never measured to pay)" \
                if baseline == "running_mean" else ""
            raise ConfigError("algo.baseline", baseline, f"one of {', '.join(ADVANTAGE_BASELINES)}{removed}",
                              "e.g. algo.baseline=batch_mean")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ConfigError("train.gamma", gamma, "a discount in [0, 1]", "e.g. train.gamma=0.9")
        if float(entropy_coeff) < 0.0:
            raise ConfigError("algo.entropy_coeff", entropy_coeff, "a non-negative weight", "algo.entropy_coeff=0 disables it")
        check_int(groups, "agents", expected="a positive number of agents")
        if normalisers not in NORMALISERS:
            raise ConfigError("normalisers", normalisers, f"one of {', '.join(NORMALISERS)}",
                              "normalisers='masks' (compute=fast) or 'visits' (compute=fastest)")
        if normalisers != "masks" and not episode_static:
            raise ConfigError("normalisers", normalisers, "'masks' for logits that change within an episode "
                              "(episode_static=False: there are no per-episode normalisers to sum otherwise)",
                              "normalisers='masks'")
        super().__init__()
        self.normalisers = normalisers
        self.actor_network = actor_network
        self.gamma, self.baseline = float(gamma), baseline
        self.entropy_coeff = float(entropy_coeff)
        self.episode_static = bool(episode_static)
        self.groups = groups

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self):
        keys = [self.tensor_keys.action, ("next", self.tensor_keys.reward), ("next", self.tensor_keys.done)]
        return list(dict.fromkeys([*keys, *self.actor_network.in_keys]))

    @property
    def out_keys(self):
        keys = ["loss_objective"] + (["loss_entropy"] if self.entropy_coeff > 0 else [])
        return keys + ["entropy", "return", "baseline", "episodes", "frames_dropped"] + (
            ["group_loss"] if self.groups > 1 else [])

    # ------------------------------------------------------------- the loss
    def forward(self, tensordict: TensorDictBase, episode_params: TensorDictBase | None = None) -> TensorDictBase:
        """The losses of a ``[B, T]`` rollout.

        Args:
            tensordict: the rollout.
            episode_params: with ``episode_static``, the ``[B]`` distribution parameters of
                every episode computed *with gradients* by the current weights (e.g.
                :attr:`keys_rl.nn.EpisodeParamsCache.graph_params`): used instead of the
                network's forward pass, and cheaper in the backward pass than the same
                parameters stored as ``[B, T]`` broadcast entries of the rollout.
        """
        self._check(tensordict, episode_params)
        keys = self.tensor_keys
        tensordict, dropped = self._episodes(tensordict, episode_params)
        B = tensordict.shape[0] // self.groups  # rows per agent
        # returns: reward-to-go over each episode's own steps
        valid = valid_steps(self._get(tensordict, ("next", keys.done), "done"))
        returns = reward_to_go(self._get(tensordict, ("next", keys.reward), "reward"), valid, self.gamma)
        # baseline (within each agent's rows) and advantage
        baseline = self._baseline(self._per_agent(returns), self._per_agent(valid)).reshape(returns.shape)
        advantage = (returns - baseline)[valid]
        # log-probabilities of the stored actions under the current weights, at the valid steps
        action = self._get(tensordict, keys.action, "action")[valid]
        log_prob, entropy = self._log_prob_entropy(tensordict, valid, action, episode_params)
        # the REINFORCE objective and the entropy bonus
        terms = -(advantage.detach() * log_prob)
        out = {"loss_objective": terms.sum() / B}
        if self.entropy_coeff > 0:
            out["loss_entropy"] = -self.entropy_coeff * entropy.sum() / B
        out.update(self._statistics(terms, entropy, returns, baseline, valid))
        out["episodes"] = torch.tensor(tensordict.shape[0])
        out["frames_dropped"] = torch.tensor(dropped)
        return TensorDict(out, batch_size=[])

    def _check(self, tensordict: TensorDictBase, episode_params: TensorDictBase | None) -> None:
        if episode_params is not None and not self.episode_static:
            raise ValueError("ReinforceLoss: episode_params need episode_static=True.")
        if tensordict.ndim != 2:
            raise ValueError(
                f"ReinforceLoss expects a rollout of batch size [B, T] (rows of consecutive steps), got "
                f"{list(tensordict.batch_size)}. A replay buffer's flat sample [M] loses the rows: store each collected "
                "[B, T] batch as one item (ReplayBuffer(storage=LazyTensorStorage(n)); rb.add(batch)) and pass "
                "rb.sample(k).reshape(-1, T); or pass the collector's batches as they come.")
        if tensordict.shape[0] % self.groups:
            raise ValueError(f"ReinforceLoss(groups={self.groups}) needs a multiple of {self.groups} rows, "
                             f"got {tensordict.shape[0]}.")

    def _episodes(self, tensordict: TensorDictBase, episode_params: TensorDictBase | None
                  ) -> tuple[TensorDictBase, int]:
        """``(rows, dropped)``: whole-episode rows (checked), or a collector batch's episodes and its frames in none."""
        keys = self.tensor_keys
        done_key = ("next", keys.done)
        self._get(tensordict, done_key, "done")
        if tensordict.get(keys.traj_ids, None) is None:
            check_episode_rows(tensordict, done_key=done_key, init_key=keys.is_init, step_key=keys.goal_count)
            return tensordict, 0
        if self.groups > 1 or episode_params is not None:
            raise KeysRLError(f"ReinforceLoss: a collector batch (it holds {keys.traj_ids!r}) is split into episodes, "
                              "so it takes neither groups > 1 (a stack's rows per agent) nor episode_params (one per "
                              "row). Fix: pass whole-episode rows (keys_rl.envs.rollout.rollout_episodes) for those.")
        return split_episodes(tensordict, done_key=done_key, traj_key=keys.traj_ids, init_key=keys.is_init,
                              step_key=keys.goal_count)

    @staticmethod
    def _get(tensordict: TensorDictBase, key, name: str) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(f"ReinforceLoss: the rollout has no entry {key!r} ({name}). "
                           f"Rename it with loss.set_keys({name}=...) if it is stored under another key.")
        return value

    def _per_agent(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, T]`` -> ``[groups, B / groups, T]`` (unchanged for one agent)."""
        return x if self.groups == 1 else x.view(self.groups, -1, x.shape[-1])

    # ------------------------------------------------------------- baseline
    def _baseline(self, returns: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """``[..., B, T]`` baselines of ``[..., B, T]`` returns (leading dims: agents of a stack)."""
        if self.baseline == "none":
            return torch.zeros_like(returns)
        n = valid.sum(-2, keepdim=True)  # batch_mean
        total = returns.sum(-2, keepdim=True)  # returns are 0 on invalid steps
        others = torch.where(valid, total - returns, total)
        count = torch.where(valid, n - 1, n)
        return torch.where(count > 0, others / count.clamp_min(1), 0.0)

    # ------------------------------------------------------------- log-probabilities
    def _log_prob_entropy(self, tensordict: TensorDictBase, valid: torch.Tensor, action: torch.Tensor,
                          given: TensorDictBase | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log_prob, entropy)`` ``[M]`` of the stored ``action`` ``[M]`` at the ``valid`` steps.

        The actor's distribution's ``log_prob`` and ``entropy`` at every valid step
        (:mod:`keys_rl.objectives.log_prob`: the per-step reference, or with
        ``episode_static`` each episode's parameters by the per-episode normalisers, or where
        those decline the per-step softmax over them). The entropy is only differentiated
        when ``entropy_coeff > 0`` (a logged statistic otherwise).
        """
        actor = self.actor_network
        entropy_grad = torch.is_grad_enabled() and self.entropy_coeff > 0
        if not self.episode_static:
            return step_log_prob_entropy(actor, per_step_params(actor, tensordict, valid), action, entropy_grad)
        episode = episode_params(actor, tensordict, given)
        out = self._episode_log_prob_entropy(tensordict, valid, episode, entropy_grad)
        if out is None:
            out = step_log_prob_entropy(actor, broadcast_params(actor, tensordict, valid, episode), action, entropy_grad)
        return out

    def _episode_log_prob_entropy(self, tensordict: TensorDictBase, valid: torch.Tensor,
                                  episode: tuple[TensorDictBase, list], entropy_grad: bool
                                  ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The per-episode normalisers' ``(log_prob, entropy)``, or None to take the per-step softmax.

        :func:`~keys_rl.objectives.log_prob.static_log_prob_entropy` of the rollout's
        ``[B, T]`` actions.
        """
        action = tensordict.get(self.tensor_keys.action)
        return static_log_prob_entropy(self.actor_network, tensordict, valid, action, episode, entropy_grad,
                                       self.normalisers)

    # ------------------------------------------------------------- logged statistics
    def _statistics(self, terms: torch.Tensor, entropy: torch.Tensor, returns: torch.Tensor, baseline: torch.Tensor,
                    valid: torch.Tensor) -> dict:
        """``entropy``, ``return``, ``baseline`` (and per agent ``group_loss``), detached, for logging."""
        G = self.groups
        B = returns.shape[0] // G
        if G == 1:
            return {"entropy": entropy.detach().mean(), "return": returns[:, 0].mean().detach(),
                    "baseline": baseline[valid].mean().detach()}
        # per agent, from its own (contiguous) valid steps: what a single run of it computes
        counts = valid.view(G, -1).sum(1).tolist()

        def per(x, f):
            return torch.stack([f(part) for part in x.detach().split(counts)])

        loss = per(terms, lambda t: t.sum() / B)
        if self.entropy_coeff > 0:
            loss = loss + per(entropy, lambda e: -self.entropy_coeff * e.sum() / B)
        return {"entropy": per(entropy, torch.mean),
                "return": torch.stack([r.mean() for r in returns[:, 0].detach().split(B)]),
                "baseline": per(baseline[valid], torch.mean), "group_loss": loss}
