"""keys_rl.nn: the policy network (reference and fast form, PyG-built variants), its sampling distribution and actor wrappers."""

from keys_rl.nn.gcn import GCNLayer, GCNPolicyNet, gcn_norm
from keys_rl.nn.shared_maps import layout_groups, under_vmap
from keys_rl.nn.fast_gcn import FastGCNPolicyNet
from keys_rl.nn.pyg_data import graph_tensors, hetero_inputs, to_dense_logits, to_pyg_batch
from keys_rl.nn.pyg import CONVS, HETERO_CONVS, PyGPolicyNet, make_conv
from keys_rl.nn.distributions import (InverseCDFMaskedCategorical, inverse_cdf_sample, masked_categorical_keys,
                                      masked_probs)
from keys_rl.nn.wave_uniforms import WaveUniforms
from keys_rl.nn.actor import (FINITE_NEG_INF, MODELS, POLICY_IN_KEYS, POLICY_NETS, MapReader, build_actor, build_net,
                             make_actor, policy_in_keys, policy_net, reads_history)
from keys_rl.nn.episode_cache import EpisodeParamsCache
from keys_rl.nn.stack import StackedPolicyNet
from keys_rl.nn.critic import CRITIC_IN_KEYS, GCNValueNet, build_critic

__all__ = ['FINITE_NEG_INF', 'MapReader', 'CRITIC_IN_KEYS', 'GCNValueNet', 'build_critic', 'CONVS', 'EpisodeParamsCache', 'FastGCNPolicyNet', 'GCNLayer', 'GCNPolicyNet', 'HETERO_CONVS',
           'InverseCDFMaskedCategorical',
           'MODELS', 'POLICY_IN_KEYS', 'POLICY_NETS', 'PyGPolicyNet', 'StackedPolicyNet', 'WaveUniforms', 'build_actor',
           'build_net', 'gcn_norm', 'graph_tensors', 'hetero_inputs', 'inverse_cdf_sample', 'layout_groups',
           'make_actor', 'make_conv', 'masked_categorical_keys', 'masked_probs', 'policy_in_keys', 'policy_net',
           'reads_history', 'to_dense_logits', 'to_pyg_batch', 'under_vmap']
