# The LightGlue match cache of hard rendered rooms (data=rendered_photo_hard: repeated
# structure, low texture, illumination change, blur, noise, JPEG, scale change, occluders):
# ALIKED + LightGlue matches with labels from depth, built once by
#   python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo_hard \
#       cache_root=~/.cache/twoview/match_cache/rendered_lg_hard split=train num_pairs=N
# (and split=val, split=test) into <match_cache_dir>/<split>.
defaults:
  - rendered_lg
  - _self_

match_cache_dir: ~/.cache/twoview/match_cache/rendered_lg_hard
