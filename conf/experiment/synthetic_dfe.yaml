# @package _global_
# CPU twin of the dfe rows (megadepth_dfe, scannet_dfe): the DFE head in place of the
# default job's IHLS head, on the same embedded synthetic data and schedule.
#   python train.py experiment=synthetic_dfe ; python eval.py estimator=dfe ckpt=PATH
defaults:
  - override /model: dfe
