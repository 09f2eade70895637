# DISK + LightGlue matches of the hard rendered rooms (the pairs of data=rendered_photo_hard,
# as data=rendered_lg_hard), tau = DISK+LG's 4 channels (schema read from the train cache):
#   python scripts/build_match_cache.py matcher=disk_lightglue data=rendered_photo_hard \
#       cache_root=~/.cache/twoview/match_cache/rendered_disk_hard split=train num_pairs=N
defaults:
  - rendered_lg_hard
  - _self_

match_cache_dir: ~/.cache/twoview/match_cache/rendered_disk_hard
