# @package _global_
# The DFE head on the cached LightGlue matches of rendered rooms (as rendered_lg_ihls).
#   python train.py experiment=rendered_lg_dfe [data.match_cache_dir=DIR]
defaults:
  - rendered_lg_ihls
  - override /model: dfe
  - override /estimator: dfe
