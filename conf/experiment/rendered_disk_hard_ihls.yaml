# @package _global_
# The IHLS geometry head on DISK + LightGlue matches of the hard rendered rooms (as
# rendered_lg_hard_ihls, with data=rendered_disk_hard's cache).
#   python train.py experiment=rendered_disk_hard_ihls [seed=S]
defaults:
  - rendered_lg_hard_ihls
  - override /data: rendered_disk_hard
  - override /benchmark: rendered_disk_hard

final_eval:
  benchmarks: [rendered_disk_hard]
