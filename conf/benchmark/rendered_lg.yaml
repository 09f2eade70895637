# Cached ALIKED + LightGlue matches of rendered rooms (test textures unseen in training),
# exact pose from the renderer: <data.match_cache_dir>/test, built by
#   python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo split=test num_pairs=300
#   python eval.py benchmark=rendered_lg "compare=[ransac,magsac_px,poselib,ihls]"
name: rendered_lg
dataset:
  _target_: twoview.data.MatchCacheDataset
  root: ${data.match_cache_dir}/test
  max_matches: 2048
  name: rendered_lg
max_pairs: null
