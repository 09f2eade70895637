# @package _global_
# CPU twin of the ihls rows (megadepth_ihls, scannet_ihls): the geometry head on embedded
# synthetic matches, i.e. the default job (synthetic_cpu).
#   python train.py experiment=synthetic_ihls ; python eval.py experiment=synthetic_ihls ckpt=PATH
defaults:
  - synthetic_cpu
  - override /benchmark: synthetic_hard
  - override /estimator: learned
