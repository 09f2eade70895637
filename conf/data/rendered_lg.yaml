# The LightGlue match cache of rendered rooms (twoview.lit.MatchCacheDataModule): ALIKED +
# LightGlue matches of data=rendered_photo pairs with labels from depth, built once by
#   python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo split=train num_pairs=N
# (and split=val, split=test) into <match_cache_dir>/<split>. Point match_cache_dir at
# another folder with data.match_cache_dir=DIR.
_target_: twoview.lit.MatchCacheDataModule
match_cache_dir: ~/.cache/twoview/match_cache/rendered_lg
train:
  split: train
  num_pairs: null
val:
  split: val
  num_pairs: null
test: null
max_matches: 2048
batch_size: 8
num_workers: 0
# > 0: a curriculum on the outlier ratio over the first N epochs, easiest pairs first
# (needs trainer.reload_dataloaders_every_n_epochs=1; experiment=rendered_lg_hard_ihls_curriculum)
curriculum_epochs: 0
