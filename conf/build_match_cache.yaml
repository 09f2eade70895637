# python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo \
#     split=train num_pairs=N [out_dir=DIR]
# Runs the matcher once per pair of data.<split> and stores its matches, tau and the
# ground-truth labels from depth as npz shards plus manifest.json (resumable; a folder built
# with another configuration is refused).
defaults:
  - _self_
  - matcher: aliked_lightglue
  - data: rendered_photo
  - paths: default
  - hydra: default

task_name: build_match_cache
seed: 0
split: ???
num_pairs: ???
# where the three splits of a cache live; the training and benchmark configs read
# data.match_cache_dir (conf/data/rendered_lg.yaml), the same folder by default
cache_root: ~/.cache/twoview/match_cache/rendered_lg
out_dir: ${cache_root}/${split}
shard_size: 20
# ground truth: V correspondences per pair for the loss, the inlier threshold (pixels of
# transfer error through depth) and the relative depth tolerance of the occlusion check
num_gt: 1024
inlier_px: 3.0
depth_tol: 0.01
progress: true
# processes matching shards in parallel, one torch thread each (1: this process alone)
workers: 1
