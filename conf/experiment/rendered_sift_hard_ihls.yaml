# @package _global_
# The IHLS geometry head on SIFT's matches of the hard rendered rooms (as
# rendered_lg_hard_ihls, with data=rendered_sift_hard's cache).
#   python train.py experiment=rendered_sift_hard_ihls [seed=S]   # also _dfe, _gradransac
defaults:
  - rendered_lg_hard_ihls
  - override /data: rendered_sift_hard
  - override /benchmark: rendered_sift_hard

final_eval:
  benchmarks: [rendered_sift_hard]
