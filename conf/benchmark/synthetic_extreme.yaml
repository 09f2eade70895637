# fixed benchmark split: 500 pairs, seed 0
name: synthetic_extreme
dataset:
  _target_: twoview.data.SyntheticTwoView
  split: synthetic_extreme
  seed: 0
max_pairs: null
