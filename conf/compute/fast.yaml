# compute=fast: the exact shortcuts only (shared maps, logits once per episode, inverse-CDF sampling, lean rollouts):
# the same weights bit for bit as keys_rl up to 7e637b7 made by default. keys_rl/compute/__init__.py.
defaults:
  - _process
  - _self_
name: fast
