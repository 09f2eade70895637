# fixed benchmark split: 500 pairs, seed 0
name: synthetic_hard
dataset:
  _target_: twoview.data.SyntheticTwoView
  split: synthetic_hard
  seed: 0
max_pairs: null
