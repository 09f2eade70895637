# @package _global_
# CPU twin of the ihls_e2e rows (megadepth_ihls_e2e, scannet_ihls_e2e): rendered_end2end.
#   python train.py experiment=rendered_ihls_e2e
defaults:
  - rendered_end2end
