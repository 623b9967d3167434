# compute=fastest (the default): every exact shortcut, and two that equal the fast form up to float rounding
# (the MLP once per distinct node embedding; the loss's normalisers from the visits). keys_rl/compute/__init__.py.
defaults:
  - _process
  - _self_
name: fastest
