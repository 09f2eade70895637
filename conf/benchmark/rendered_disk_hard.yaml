# The test split of DISK + LightGlue's cache of the hard rendered rooms (data=rendered_disk_hard).
defaults:
  - rendered_lg_hard
  - _self_

name: rendered_disk_hard
dataset:
  name: rendered_disk_hard
