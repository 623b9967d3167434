r"""Training objectives as TorchRL ``LossModule`` subclasses.

:class:`ReinforceLoss` is the paper's REINFORCE ("Training the Graph Convolutional Policy
Network"). A proxy-task loss for pre-training (the paper's "A Proxy Task for Pre-Training
the Policy Network") can live beside it as another ``LossModule`` over the same network.

REINFORCE on a batch of ``B`` episodes stored as a rollout ``[B, T]`` (row ``b`` holds one
episode from its first step, as :meth:`~torchrl.envs.EnvBase.rollout` of full episodes
returns them). Steps after an episode's first ``done`` are padding and carry no weight.
With reward-to-go :math:`G_{b,t} = \sum_{k \ge t} \gamma^{k-t} r_{b,k}` and a baseline
:math:`\beta_{b,t}`,

.. math::

    \mathcal{L}_{\mathrm{objective}} = -\frac{1}{B} \sum_{b=1}^{B} \sum_{t \in \mathrm{valid}(b)}
        (G_{b,t} - \beta_{b,t}) \log \pi_\theta(a_{b,t} \mid s_{b,t}),

an unbiased estimate of :math:`-\nabla_\theta \mathbb{E}[G_0]` for the baselines below
(each is independent of the episode's own actions):

* ``"none"``: :math:`\beta = 0` (plain REINFORCE, the paper);
* ``"batch_mean"``: leave-one-out mean of :math:`G_{\cdot,t}` over the *other* episodes
  of the batch that are still running at step ``t`` (0 if there is none);
* ``"running_mean"``: exponential moving average of :math:`G_{\cdot,t}` per step ``t``
  over earlier batches (bias-corrected; 0 before the first update).

The log-probabilities are recomputed by the actor from the stored observations and the
stored ``action_mask`` (not read from ``action_log_prob``), so the loss is exact whatever
the data went through. An optional entropy bonus adds
:math:`\mathcal{L}_{\mathrm{entropy}} = -\frac{c}{B}\sum_{b,t} \mathcal{H}[\pi_\theta(\cdot \mid s_{b,t})]`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from keys_rl import keys as K
from keys_rl.errors import ConfigError
from keys_rl.masks import UNDERFLOW, any_true, masked_exp, masked_sums, outside

__all__ = ["BASELINES", "ReinforceLoss", "episode_stats", "reward_to_go", "valid_steps"]

BASELINES = ("none", "batch_mean", "running_mean")


def valid_steps(done: torch.Tensor) -> torch.Tensor:
    """``[B, T]`` bool: steps up to and including each row's first ``done``.

    Args:
        done: ``[B, T]`` or ``[B, T, 1]`` done flags of the transitions (``("next", "done")``).
    """
    done = done.reshape(done.shape[0], done.shape[1]).to(torch.long)
    return (done.cumsum(1) - done) == 0


def reward_to_go(reward: torch.Tensor, valid: torch.Tensor, gamma: float) -> torch.Tensor:
    r""":math:`G_t = \sum_{k \ge t} \gamma^{k-t} r_k` over the valid steps of each row (0 elsewhere).

    Shapes:
        - **reward:** ``[B, T]`` (or ``[B, T, 1]``); **valid:** ``[B, T]``
        - **output:** ``[B, T]``
    """
    reward = torch.where(valid, reward.reshape(valid.shape), 0.0)
    out = torch.zeros_like(reward)
    acc = torch.zeros_like(reward[:, 0])
    for t in range(reward.shape[1] - 1, -1, -1):
        acc = reward[:, t] + gamma * acc
        out[:, t] = acc
    return torch.where(valid, out, 0.0)


def episode_stats(rollout: TensorDictBase, reward_key: NestedKey = K.REWARD, done_key: NestedKey = K.DONE) -> dict:
    """Per-episode ``success`` ``[B]`` (any positive reward), ``steps`` ``[B]`` and ``return`` of a ``[B, T]`` rollout."""
    done = rollout.get(("next", done_key))
    valid = valid_steps(done)
    reward = torch.where(valid, rollout.get(("next", reward_key)).reshape(valid.shape), 0.0)
    return {"success": (reward > 0).any(1), "steps": valid.sum(1), "return": reward.sum(1)}


class ReinforceLoss(LossModule):
    r"""REINFORCE with reward-to-go, an optional baseline and an optional entropy bonus.

    Args:
        actor_network: a probabilistic actor (e.g. :func:`keys_rl.nn.make_actor`)
            whose ``get_dist`` rebuilds the action distribution from observations.

    Keyword Args:
        gamma: discount of the reward-to-go (1.0: undiscounted).
        baseline: ``"none"``, ``"batch_mean"`` or ``"running_mean"`` (see the module doc).
        baseline_decay: decay of the ``running_mean`` baseline per update.
        entropy_coeff: weight :math:`c` of the entropy bonus; 0 disables ``loss_entropy``.
        horizon: longest episode the ``running_mean`` baseline has slots for (the env's
            budget).
        episode_static: the actor's distribution parameters (the logits, not the mask)
            stay the same within an episode, so they are computed once per episode from
            its first observation and combined with every step's stored mask. Exact for
            :class:`~keys_rl.nn.GCNPolicyNet` (it reads the map and the target, which
            do not change within an episode) and ``T`` times cheaper; leave it False for
            actors that read step-dependent inputs. If the rollout's first step already
            holds those parameters *with gradients* (collected by
            :class:`~keys_rl.nn.EpisodeParamsCache` with ``keep_graph=True`` and the
            current weights), they are used as they are and the loss runs no forward pass;
            so are the ``episode_params`` handed to :meth:`forward`.
        groups: the rollout's rows are ``groups`` independent agents of ``B / groups``
            rows each, agent after agent (a stack, :mod:`keys_rl.envs.stack`). Baselines are
            computed within each agent's rows, each agent's objective is normalised by its
            own row count, ``loss_objective`` is the sum of the agents' objectives (so each
            agent's parameters get exactly its own gradient), and the logged statistics
            become ``[groups]`` vectors, with ``group_loss`` (each agent's own loss, logged only)
            beside them.

    Input keys (rename with :meth:`set_keys`): ``action``, ``("next", "reward")``,
    ``("next", "done")`` and the actor's ``in_keys`` (observations and ``action_mask``).

    Returns:
        a TensorDict with ``loss_objective``, ``loss_entropy`` (if ``entropy_coeff > 0``)
        and, for logging, ``entropy``, ``return`` (mean :math:`G_0`) and ``baseline``
        (mean :math:`\beta` over valid steps), all scalars.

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
        """

        action: NestedKey = K.ACTION
        reward: NestedKey = K.REWARD
        done: NestedKey = K.DONE

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    actor_network: ProbabilisticTensorDictSequential

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        *,
        gamma: float = 1.0,
        baseline: str = "none",
        baseline_decay: float = 0.9,
        entropy_coeff: float = 0.0,
        horizon: int = 10,
        episode_static: bool = False,
        groups: int = 1,
    ):
        if baseline not in BASELINES:
            raise ConfigError("loss.baseline", baseline, f"one of {', '.join(BASELINES)}", "e.g. loss.baseline=batch_mean")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ConfigError("loss.gamma", gamma, "a discount in [0, 1]", "e.g. loss.gamma=0.9")
        if not 0.0 <= float(baseline_decay) < 1.0:
            raise ConfigError("loss.baseline_decay", baseline_decay, "a decay in [0, 1)", "e.g. loss.baseline_decay=0.9")
        if float(entropy_coeff) < 0.0:
            raise ConfigError("loss.entropy_coeff", entropy_coeff, "a non-negative weight", "loss.entropy_coeff=0 disables it")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ConfigError("loss.horizon", horizon, "a positive number of steps (the env budget)")
        if isinstance(groups, bool) or not isinstance(groups, int) or groups < 1:
            raise ConfigError("agents", groups, "a positive number of agents")
        super().__init__()
        self.actor_network = actor_network
        self.gamma, self.baseline, self.baseline_decay = float(gamma), baseline, float(baseline_decay)
        self.entropy_coeff = float(entropy_coeff)
        self.episode_static = bool(episode_static)
        self.groups = groups
        shape = (horizon,) if groups == 1 else (groups, horizon)  # one running baseline per agent
        self.register_buffer("running_return", torch.zeros(shape))
        self.register_buffer("running_weight", torch.zeros(shape))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self):
        keys = [self.tensor_keys.action, ("next", self.tensor_keys.reward), ("next", self.tensor_keys.done)]
        return list(dict.fromkeys([*keys, *self.actor_network.in_keys]))

    @property
    def out_keys(self):
        keys = ["loss_objective"] + (["loss_entropy"] if self.entropy_coeff > 0 else [])
        return keys + ["entropy", "return", "baseline"] + (["group_loss"] if self.groups > 1 else [])

    # ------------------------------------------------------------- baseline
    def _baseline(self, returns: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """``[..., B, T]`` baselines of ``[..., B, T]`` returns (leading dims: agents of a stack)."""
        if self.baseline == "none":
            return torch.zeros_like(returns)
        if self.baseline == "batch_mean":
            n = valid.sum(-2, keepdim=True)
            total = returns.sum(-2, keepdim=True)  # returns are 0 on invalid steps
            others = torch.where(valid, total - returns, total)
            count = torch.where(valid, n - 1, n)
            return torch.where(count > 0, others / count.clamp_min(1), 0.0)
        T = returns.shape[-1]
        if T > self.running_return.shape[-1]:
            raise ConfigError("loss.horizon", self.running_return.shape[-1],
                              f">= the rollout length {T} for baseline=running_mean", f"loss.horizon={T}")
        w = self.running_weight[..., :T]
        mean = torch.where(w > 0, self.running_return[..., :T] / w.clamp_min(1e-12), 0.0)
        return mean.unsqueeze(-2).expand_as(returns)

    @torch.no_grad()
    def _update_running(self, returns: torch.Tensor, valid: torch.Tensor) -> None:
        T, d = returns.shape[-1], self.baseline_decay
        n = valid.sum(-2)
        batch = torch.where(n > 0, returns.sum(-2) / n.clamp_min(1), 0.0)
        seen = (n > 0).to(returns.dtype)
        ret, wt = self.running_return[..., :T], self.running_weight[..., :T]
        ret.copy_(torch.where(n > 0, d * ret + (1 - d) * batch, ret))
        wt.copy_(d * wt * seen + (1 - d) * seen + wt * (1 - seen))

    # ------------------------------------------------------------- forward
    @staticmethod
    def _get(tensordict: TensorDictBase, key, name: str) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(f"ReinforceLoss: the rollout has no entry {key!r} ({name}). "
                           f"Rename it with loss.set_keys({name}=...) if it is stored under another key.")
        return value

    def _episode_params(self, tensordict: TensorDictBase, given: TensorDictBase | None) -> tuple[TensorDictBase, list]:
        """``(params, static)``: the ``[B]`` parameters of each episode's first step, and which keys they are."""
        actor = self.actor_network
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

    def _step_params(self, tensordict: TensorDictBase, valid: torch.Tensor,
                     episode: tuple[TensorDictBase, list] | None) -> TensorDictBase:
        """The actor's distribution parameters at the ``M`` valid steps (``episode``: :meth:`_episode_params`)."""
        actor = self.actor_network
        if episode is None:  # not episode-static: the network at every valid step
            return actor.get_dist_params(tensordict.select(*actor.in_keys, strict=False)[valid])
        params, static = episode
        steps = tensordict.select(*(k for k in actor.dist_params_keys if k not in static), strict=False)[valid]
        episode = valid.nonzero()[:, 0]
        for key in static:
            steps.set(key, params.get(key)[episode])
        return steps

    def _log_prob_entropy(self, tensordict: TensorDictBase, valid: torch.Tensor, action: torch.Tensor,
                          given: TensorDictBase | None = None):
        """``(log_prob, entropy)`` ``[M]`` of the stored actions under the actor's distribution at the valid steps.

        For :class:`~torchrl.modules.MaskedCategorical` with a dense mask (the GCN actor)
        both come from :func:`~keys_rl.nn.masked_probs` of the parameters —
        the distribution's own normalised logits up to float rounding — without building
        the distribution (its ``logsumexp`` normalisation is the slow part on CPU); other
        distributions use their ``log_prob`` and ``entropy``. The entropy is only
        differentiated when ``entropy_coeff > 0`` (a logged statistic otherwise).
        """
        from keys_rl.nn import masked_categorical_keys, masked_probs

        actor = self.actor_network
        keys = masked_categorical_keys(actor)
        entropy_grad = torch.is_grad_enabled() and self.entropy_coeff > 0
        episode = self._episode_params(tensordict, given) if self.episode_static else None
        if keys is not None and episode is not None:
            out = self._episode_log_prob_entropy(tensordict, valid, keys, entropy_grad, episode)
            if out is not None:
                return out
        steps = self._step_params(tensordict, valid, episode)
        logits, mask = (steps.get(keys[0], None), steps.get(keys[1], None)) if keys else (None, None)
        if logits is None or mask is None or mask.dtype != torch.bool or mask.shape != logits.shape:
            dist = actor.build_dist_from_params(steps)
            log_prob = dist.log_prob(action)
            with torch.set_grad_enabled(entropy_grad):
                return log_prob, dist.entropy()
        p, log_p = masked_probs(logits, mask)  # 0 and -inf outside the mask
        a = action[..., None].long()
        log_prob = log_p.gather(-1, a).squeeze(-1)
        with torch.set_grad_enabled(entropy_grad):
            # H = log Z - E_p[x] with log Z = x_a - log p_a: no product with the -inf entries of log p
            entropy = logits.gather(-1, a).squeeze(-1) - log_prob - (p * logits).sum(-1)
        return log_prob, entropy

    def _episode_log_prob_entropy(self, tensordict: TensorDictBase, valid: torch.Tensor, keys: tuple,
                                  entropy_grad: bool, episode: tuple[TensorDictBase, list]
                                  ) -> tuple[torch.Tensor, torch.Tensor] | None:
        r"""The masked softmax's ``(log_prob, entropy)`` from each episode's logits and every step's mask, or None.

        With episode-static logits :math:`x` (``[B, N]``) the step normaliser is
        :math:`Z_t = \sum_n m_{tn} w_n` with :math:`w = e^{x - \max x}` on the first mask,
        and :math:`\sum_n p_{tn} x_n = \sum_n m_{tn} w_n x_n / Z_t`: two ``[B, T, N] @ [B, N]``
        products instead of a masked ``log_softmax`` over every valid step's ``[N]`` row,
        the same values up to float rounding. None (use the per-step path) when the
        shapes do not fit, a mask leaves the first mask's support, or a normaliser underflows.
        """
        logits_key, mask_key = keys
        params, static = episode
        logits, mask = params.get(logits_key, None), tensordict.get(mask_key, None)
        action = tensordict.get(self.tensor_keys.action, None)
        if (logits is None or mask is None or action is None or mask.dtype != torch.bool or mask.ndim != 3
                or logits.shape != mask[:, 0].shape or logits_key not in static):
            return None
        first = mask[:, 0]
        if bool(any_true(outside(mask, first[:, None]))):
            return None
        w, top = masked_exp(logits, first)  # [B, N]: exp(x) on the first mask, 0 elsewhere
        x = logits - top
        # both products in one pass over the masks: Z_t and sum_n m_tn w_n x_n
        sums = masked_sums(mask, torch.stack([w, w * x], -1))[valid]  # [M, 2]
        Z = sums[:, 0]
        if bool((Z < UNDERFLOW).any()):
            return None
        log_z = Z.log()
        log_prob = x.gather(-1, action.long())[valid] - log_z
        with torch.set_grad_enabled(entropy_grad):
            entropy = log_z - sums[:, 1] / Z
        return log_prob, entropy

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
        if episode_params is not None and not self.episode_static:
            raise ValueError("ReinforceLoss: episode_params need episode_static=True.")
        if tensordict.ndim != 2:
            raise ValueError(f"ReinforceLoss expects a rollout of batch size [B, T], got {list(tensordict.batch_size)}.")
        keys = self.tensor_keys
        G = self.groups
        if tensordict.shape[0] % G:
            raise ValueError(f"ReinforceLoss(groups={G}) needs a multiple of {G} rows, got {tensordict.shape[0]}.")
        B, T = tensordict.shape[0] // G, tensordict.shape[1]  # rows per agent
        valid = valid_steps(self._get(tensordict, ("next", keys.done), "done"))
        returns = reward_to_go(self._get(tensordict, ("next", keys.reward), "reward"), valid, self.gamma)
        grouped = (lambda x: x) if G == 1 else (lambda x: x.view(G, B, T))
        baseline = self._baseline(grouped(returns), grouped(valid)).reshape(returns.shape)
        advantage = (returns - baseline)[valid]

        log_prob, entropy = self._log_prob_entropy(tensordict, valid, self._get(tensordict, keys.action, "action")[valid],
                                                   episode_params)
        terms = -(advantage.detach() * log_prob)
        out = {"loss_objective": terms.sum() / B}
        if self.entropy_coeff > 0:
            out["loss_entropy"] = -self.entropy_coeff * entropy.sum() / B
        if G == 1:
            out["entropy"] = entropy.detach().mean()
            out["return"] = returns[:, 0].mean().detach()
            out["baseline"] = baseline[valid].mean().detach()
        else:  # per agent, from its own (contiguous) valid steps: what a single run of it computes
            counts = valid.view(G, -1).sum(1).tolist()
            per = lambda x, f: torch.stack([f(part) for part in x.detach().split(counts)])  # noqa: E731
            loss = per(terms, lambda t: t.sum() / B)
            if self.entropy_coeff > 0:
                loss = loss + per(entropy, lambda e: -self.entropy_coeff * e.sum() / B)
            out["entropy"] = per(entropy, torch.mean)
            out["return"] = torch.stack([r.mean() for r in returns[:, 0].detach().split(B)])
            out["baseline"] = per(baseline[valid], torch.mean)
            out["group_loss"] = loss
        if self.baseline == "running_mean" and self.training:
            self._update_running(grouped(returns), grouped(valid))
        return TensorDict(out, batch_size=[])


class ProxyLoss(LossModule):
    r"""Binary cross-entropy of the proxy pre-training task (paper: "A Proxy Task").

    For a minibatch of proxy maps and one query class :math:`c` (the ``target`` entry),
    the policy network's per-pose logits :math:`p_i` are trained to say whether pose
    :math:`i` sees an instance of :math:`c`:

    .. math::

        \mathcal{L} = -\frac{1}{|\mathcal{X}|}\sum_{i \in \mathcal{X}}
            w\, y_i \log \sigma(p_i) + (1 - y_i) \log(1 - \sigma(p_i))

    over the pose nodes :math:`\mathcal{X}` only, with ``pos_weight`` :math:`w` (1 in
    the paper). Landmark nodes never enter the loss.

    Args:
        actor_network: the actor of :func:`keys_rl.nn.make_actor` (or a
            :class:`~keys_rl.nn.GCNPolicyNet`); the same weights the navigation task uses.

    Keyword Args:
        pos_weight: weight of positive poses (positives are rare: a few percent).

    Input keys (rename with :meth:`set_keys`): ``proxy_label`` (``[B, N]`` bool),
    ``pose_mask`` and the network's observation keys (``target`` holds the query class).

    Returns:
        a TensorDict with ``loss_proxy`` (scalar).

    Example:
        >>> import torch
        >>> from keys_rl.nn import build_actor
        >>> from keys_rl.world import Ontology
        >>> from keys_rl.pretrain import proxy_batch
        >>> from keys_rl.world import WorldConfig
        >>> onto = Ontology.load("paper")
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, onto)
        >>> batch = proxy_batch(4, WorldConfig(num_poses=50), onto, torch.Generator().manual_seed(0))
        >>> ProxyLoss(actor)(batch)["loss_proxy"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys of :class:`ProxyLoss`.

        Attributes:
            label: per-node proxy labels. Defaults to ``"proxy_label"``.
            pose_mask: which nodes are poses. Defaults to ``"pose_mask"``.
        """

        label: NestedKey = K.PROXY_LABEL
        pose_mask: NestedKey = K.POSE_MASK

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, actor_network, *, pos_weight: float = 1.0):
        if not float(pos_weight) > 0:
            raise ConfigError("pretrain.pos_weight", pos_weight, "a positive weight", "pretrain.pos_weight=1.0")
        super().__init__()
        self.actor_network = actor_network
        self.register_buffer("pos_weight", torch.tensor(float(pos_weight)))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @staticmethod
    def pose_logits(network, tensordict: TensorDictBase) -> torch.Tensor:
        """Per-node logits of the policy network (``action_mask`` = the poses to score)."""
        from keys_rl.nn import GCNPolicyNet, policy_net

        net = network if isinstance(network, GCNPolicyNet) else policy_net(network)
        return net(*(tensordict.get(k) for k in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.POSE_MASK)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        logits = self.pose_logits(self.actor_network, tensordict)
        pose = tensordict.get(self.tensor_keys.pose_mask)
        label = tensordict.get(self.tensor_keys.label)[pose].to(logits.dtype)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits[pose], label, pos_weight=self.pos_weight)
        return TensorDict({"loss_proxy": loss}, batch_size=[])
