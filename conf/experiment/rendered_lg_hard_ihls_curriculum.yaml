# @package _global_
# rendered_lg_hard_ihls with a curriculum on the outlier ratio: epoch 0 trains on the third of
# the train pairs with the fewest outliers, epoch 1 on two thirds, then on all of them
# (twoview.lit.MatchCacheDataModule's curriculum_epochs).
#   python train.py experiment=rendered_lg_hard_ihls_curriculum [seed=S]
defaults:
  - rendered_lg_hard_ihls

data:
  curriculum_epochs: 2
trainer:
  reload_dataloaders_every_n_epochs: 1
