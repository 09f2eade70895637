_target_: twoview.lit.SyntheticDataModule
train:
  split: train
  num_pairs: 2000
  num_matches: [256, 512]
  max_matches: 512
val:
  split: val
  num_pairs: 64
  num_matches: [256, 512]
  max_matches: 512
test: null
batch_size: 16
num_workers: 0
# keep the generated pairs in memory across epochs (identical data, no regeneration)
cache: true
seed: ${seed}
