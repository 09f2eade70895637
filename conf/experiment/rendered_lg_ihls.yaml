# @package _global_
# The IHLS geometry head trained on a real matcher's output: cached ALIKED + LightGlue
# matches of rendered rooms (data=rendered_lg, <data.match_cache_dir>/{train,val}), tau =
# LightGlue's 4 channels (schema read from the train cache's manifest), then every
# estimator on the cached test pairs (benchmark=rendered_lg, textures unseen in training).
#   python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo split=train num_pairs=N
#   (and split=val, split=test), then
#   python train.py experiment=rendered_lg_ihls [data.match_cache_dir=DIR] [seed=S]
defaults:
  - override /data: rendered_lg
  - override /benchmark: rendered_lg
  - override /estimator: learned

model:
  tau_schema: ${twoview_cache_tau_schema:${data.match_cache_dir}/train}
# 5 epochs of the 220-pair cache and 40 validation pairs: the schedule of the measured
# 3-seed table (docs/RESULTS.md); LightGlue's matches are clean, and validation AUC@5
# stops moving after the first epoch
trainer:
  max_epochs: 5
  max_time: "00:00:25:00"
data:
  val:
    num_pairs: 40
final_eval:
  benchmarks: [rendered_lg]
  max_pairs: null
  estimators: [ransac, magsac_px, poselib, ihls, learned]
