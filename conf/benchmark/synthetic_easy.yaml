# fixed benchmark split: 500 pairs, seed 0
name: synthetic_easy
dataset:
  _target_: twoview.data.SyntheticTwoView
  split: synthetic_easy
  seed: 0
max_pairs: null
