# The test split of SIFT's cache of the hard rendered rooms (data=rendered_sift_hard).
defaults:
  - rendered_lg_hard
  - _self_

name: rendered_sift_hard
dataset:
  name: rendered_sift_hard
