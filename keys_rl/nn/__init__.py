"""keys_rl.nn."""

from keys_rl.nn.gcn import EpisodeParamsCache, GCNLayer, GCNPolicyNet, POLICY_IN_KEYS, WaveUniforms, build_actor, gcn_normalization, InverseCDFMaskedCategorical, layout_groups, make_actor, masked_categorical_keys, masked_probs, policy_net
from keys_rl.nn.stack import StackedPolicyNet

__all__ = ['EpisodeParamsCache', 'GCNLayer', 'GCNPolicyNet', 'InverseCDFMaskedCategorical', 'POLICY_IN_KEYS', 'StackedPolicyNet', 'WaveUniforms', 'build_actor', 'gcn_normalization', 'layout_groups', 'make_actor', 'masked_categorical_keys', 'masked_probs', 'policy_net']
