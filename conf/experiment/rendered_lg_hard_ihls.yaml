# @package _global_
# The IHLS geometry head on the cached LightGlue matches of hard rendered rooms
# (data=rendered_lg_hard: repeated structure, low texture, illumination change, blur, noise,
# JPEG, scale change, occluders), evaluated on its test split (textures unseen in training).
# Cache first (README, "Harder rendered rooms"), then
#   python train.py experiment=rendered_lg_hard_ihls [seed=S]   # also _dfe, _gradransac
defaults:
  - rendered_lg_ihls
  - override /data: rendered_lg_hard
  - override /benchmark: rendered_lg_hard

data:
  val:
    num_pairs: 200
final_eval:
  benchmarks: [rendered_lg_hard]
