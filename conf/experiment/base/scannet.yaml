# @package _global_
# What every scannet_* row evaluates: the scannet1500 benchmark (640x480) on the matches
# of LoFTR indoor (border_removal 0) with loftr_weights, the official indoor checkpoint.
defaults:
  - override /benchmark: scannet1500
  - override /matcher: loftr

loftr_weights: null
matcher:
  config: indoor
  border_removal: 0
  weights: ${loftr_weights}
