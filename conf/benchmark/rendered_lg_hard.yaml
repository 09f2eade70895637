# Cached ALIKED + LightGlue matches of hard rendered rooms (data=rendered_lg_hard; test
# textures unseen in training), exact pose from the renderer: <data.match_cache_dir>/test,
#   python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo_hard \
#       cache_root=~/.cache/twoview/match_cache/rendered_lg_hard split=test num_pairs=300
#   python eval.py data=rendered_lg_hard benchmark=rendered_lg_hard "compare=[ransac,magsac_px,poselib,ihls]"
defaults:
  - rendered_lg
  - _self_

name: rendered_lg_hard
dataset:
  name: rendered_lg_hard
  hardness: true
