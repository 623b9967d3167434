"""The report's columns: the policies in table order, their titles and colours, the evaluation sets' titles.

A learned column is a run's ``variant`` (``conf/variant``), or its ``architecture``
(``conf/architecture``, the study of ``+experiment=architectures``) when it has one.

Example:
    >>> from keys_rl.report.columns import learned_policies, policy_order
    >>> policy_order({"oracle", "scratch", "my_variant", "random"})
    ['random', 'scratch', 'oracle', 'my_variant']
    >>> learned_policies(["random", "scratch", "target_blind", "pretrained"])
    ['scratch', 'pretrained']
"""

from __future__ import annotations

from keys_rl.baselines import BASELINES

__all__ = ["ARCHITECTURE_TITLES", "ENV_SET_TITLES", "POLICY_ORDER", "RATIO_BASELINES", "learned_policies",
           "policy_color", "policy_order", "policy_title"]

#: the architectures of ``conf/architecture``, in table order, with their column titles
ARCHITECTURE_TITLES = {
    "gcn1": "GCN, 1 layer (paper)", "gcn2": "GCN, 2 layers", "gcn3": "GCN, 3 layers", "sage": "GraphSAGE",
    "gat": "GAT, 4 heads", "gin": "GIN", "hetero_sage": "GraphSAGE, hetero",
}
#: columns of the tables, in order: baselines, the learned variants (``variant`` config group), the architectures
POLICY_ORDER = ("random", "scratch", "pretrained", "target_blind", *ARCHITECTURE_TITLES, "oracle_blind",
                "oracle_static", "oracle_prior", "oracle", "oracle_paper")
POLICY_TITLES = {
    "random": "random", "scratch": "no pre-training", "pretrained": "pre-training", "target_blind": "target-blind",
    **ARCHITECTURE_TITLES, "oracle": "oracle", "oracle_paper": "oracle_paper", "oracle_static": "oracle, no update",
    "oracle_prior": "prior oracle", "oracle_blind": "target-blind oracle",
    "scratch/ppo": "PPO, no pre-training", "scratch/a2c": "A2C, no pre-training",  # algo=ppo|a2c (keys_rl/algos)
}
#: the ceilings the learned policies' steps are divided by in the tables (when the runs evaluated them)
RATIO_BASELINES = ("oracle", "oracle_prior")
ENV_SET_TITLES = {"train": "training environment", "unseen_env": "unseen environments",
                  "unseen_classes": "unseen environments, unseen classes"}
COLORS = {"random": "#9e9e9e", "scratch": "#1f77b4", "pretrained": "#2ca02c", "target_blind": "#ff7f0e",
          "oracle": "#4d4d4d", "oracle_paper": "#8c564b", "gcn1": "#1f77b4", "gcn2": "#6baed6", "gcn3": "#08306b",
          "sage": "#2ca02c", "gat": "#d62728", "gin": "#9467bd", "hetero_sage": "#e377c2", "oracle_static": "#7f7f7f",
          "oracle_prior": "#bcbd22", "oracle_blind": "#c49c94"}
#: the colour of a policy that :data:`COLORS` does not know
OTHER_COLOR = "#17becf"


def policy_order(names) -> list[str]:
    """``names`` in :data:`POLICY_ORDER`, unknown names after them, sorted."""
    known = [p for p in POLICY_ORDER if p in names]
    return known + sorted(n for n in names if n not in POLICY_ORDER)


def policy_title(policy: str) -> str:
    """The column title of ``policy`` (its name where it has none)."""
    return POLICY_TITLES.get(policy, policy)


def policy_color(policy: str) -> str:
    """The colour of ``policy`` in the figures."""
    return COLORS.get(policy, OTHER_COLOR)


def learned_policies(names) -> list[str]:
    """The learned, target-reading policies of ``names``: neither a baseline nor the target-blind variant."""
    return [p for p in names if p not in BASELINES and p != "target_blind" and not p.endswith("/target_blind")]
