# @package _global_
# Target-blind control: the same network and training, but the target embedding is zeroed,
# so the policy cannot tell which object it looks for. It can still learn "poses with rich
# furniture are good for anything"; the gap between this row and the learned rows is what
# the target's word vector earns (Table 2 of keys_rl.report).
variant: target_blind
pretrained: null
model:
  target_blind: true
