# @package _global_
# Paper table row: DFE (Ranftl & Koltun), same setup as ours, megadepth1500; stage 2 (base/megadepth_train).
#   python train.py experiment=megadepth_dfe data.root=TRAIN_ROOT data.index=INDEX loftr_weights=CKPT
#   python eval.py experiment=megadepth_dfe data.root=TEST_ROOT data.index=INDEX loftr_weights=CKPT ckpt=PATH
defaults:
  - base/megadepth_train
  - override /model: dfe
  - override /estimator: dfe
