"""How keys_rl computes, never what: one switch, ``compute=reference|fast|fastest``, read here and nowhere else.

Every fast path of keys_rl sits beside a plain reference form. Which form runs is chosen by
the ``compute`` config group alone: the entry points (``train``, ``evaluate``, ``pretrain``)
build one :class:`Compute` from it and hand it to the builders (:func:`keys_rl.nn.build_net`,
:func:`keys_rl.nn.make_actor`, :func:`keys_rl.train.builders.build_loss`, the training loop,
the evaluation), which read its fields; nothing else picks a form.

=================  ===========================  ==============================  ==============================
field              ``reference``                ``fast``                        ``fastest`` (default)
=================  ===========================  ==============================  ==============================
``fast_net``       :class:`GCNPolicyNet`:       :class:`FastGCNPolicyNet`:      as ``fast``
                   every node, every row        shared maps, allowed nodes only
``dedup_nodes``    --                           no                              the MLP once per distinct
                                                                                node embedding (1 GCN layer)
``sampler``        TorchRL's                    inverse-CDF draws from          as ``fast``
                   ``MaskedCategorical``        per-wave uniforms
``reuse_logits``   no: the loss runs the        the network once per episode;   as ``fast``
                   network on every step        its logits serve the loss
``normalisers``    per step                     ``masks``                       ``visits``
``lean_rollout``   ``env.rollout``              :func:`rollout_episodes`        as ``fast``
=================  ===========================  ==============================  ==============================

Grades of equality: ``fast`` gives ``reference``'s logits, log-probabilities and gradients up
to float rounding, and its own weights bit for bit on every run on one machine; ``fastest``
gives ``fast``'s values up to float rounding (the grouping and the subtraction change the
order of float sums). ``tests/test_compute.py`` checks the three against each other. The
logits of a network that reads the history features change within an episode: there every
mode runs the network per step (``reuse_logits`` and the normalisers do not apply).

The process settings (``threads``, ``device``, ``deterministic_algorithms``) sit in the same
group, once (``conf/compute/_process.yaml``).

Example:
    >>> c = Compute.from_config({"name": "reference", "threads": 1})
    >>> c.fast_net, c.reuse_logits, c.sampler
    (False, False, 'torchrl')
    >>> Compute().name, Compute().normalisers
    ('fastest', 'visits')
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import torch

from keys_rl.compute.process import configure_process
from keys_rl.errors import ConfigError

__all__ = ["MODES", "Compute"]

#: what each mode computes with (the table of the module docstring)
MODES = {
    "reference": {"fast_net": False, "dedup_nodes": False, "sampler": "torchrl", "reuse_logits": False,
                  "normalisers": "masks", "lean_rollout": False},
    "fast": {"fast_net": True, "dedup_nodes": False, "sampler": "inverse_cdf", "reuse_logits": True,
             "normalisers": "masks", "lean_rollout": True},
    "fastest": {"fast_net": True, "dedup_nodes": True, "sampler": "inverse_cdf", "reuse_logits": True,
                "normalisers": "visits", "lean_rollout": True},
}


@dataclass(frozen=True)
class Compute:
    """The compute mode of a run and its process settings (``conf/compute/<name>.yaml``).

    Args:
        name: one of :data:`MODES`.
        threads: torch threads (None: :func:`~keys_rl.compute.process.auto_threads`).
        device: where tensors live (``"cpu"``, ``"cuda"``, ``"cuda:1"``).
        deterministic_algorithms: ``torch.use_deterministic_algorithms``.
    """

    name: str = "fastest"
    threads: int | None = None
    device: str = "cpu"
    deterministic_algorithms: bool = True

    def __post_init__(self):
        if self.name not in MODES:
            raise ConfigError("compute", self.name, f"one of {', '.join(MODES)} (conf/compute/<name>.yaml)",
                              "compute=fastest (the default), compute=fast or compute=reference")

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> Compute:
        """From a ``compute`` config node (missing fields: the defaults above)."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in dict(cfg or {}).items() if k in known})

    @property
    def fast_net(self) -> bool:
        return MODES[self.name]["fast_net"]

    @property
    def dedup_nodes(self) -> bool:
        return MODES[self.name]["dedup_nodes"]

    @property
    def sampler(self) -> str:
        return MODES[self.name]["sampler"]

    @property
    def reuse_logits(self) -> bool:
        return MODES[self.name]["reuse_logits"]

    @property
    def normalisers(self) -> str:
        return MODES[self.name]["normalisers"]

    @property
    def lean_rollout(self) -> bool:
        return MODES[self.name]["lean_rollout"]

    @property
    def torch_device(self) -> torch.device:
        return torch.device(self.device)

    def configure_process(self, cfg) -> int:
        """Applies the process settings (threads sized from ``cfg``'s update); returns the thread count."""
        return configure_process(self.threads, self.deterministic_algorithms, cfg)
