# @package _global_
# What every megadepth_* row evaluates: the megadepth1500 benchmark (longer side 840,
# padded) on the matches of LoFTR outdoor (border_removal 2) with loftr_weights, the
# official outdoor checkpoint.
defaults:
  - override /benchmark: megadepth1500
  - override /matcher: loftr

loftr_weights: null
matcher:
  config: outdoor
  border_removal: 2
  weights: ${loftr_weights}
