# compute=reference: the paper's maths as written (GCNPolicyNet on every node, TorchRL's MaskedCategorical and
# env.rollout, per-step log-probabilities in the loss). Slow; equal to the other modes up to float rounding.
defaults:
  - _process
  - _self_
name: reference
