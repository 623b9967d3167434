# @package _global_
# Harder, layout-general regime: a fresh map layout every training episode (the id still fixes
# the hidden spawn model P); `train` evaluation also draws fresh layouts.
layouts: fresh
env:
  fresh_layouts: true
