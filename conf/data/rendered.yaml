# Rendered textured rooms with exact depth (twoview.data.RenderedTwoView): image pairs for
# the matcher / head / end-to-end stages on CPU, nothing downloaded.
_target_: twoview.lit.ImagePairDataModule
# the dataset configs are built in setup(), so the checkpointed hparams stay plain data
_recursive_: false
train:
  _target_: twoview.data.RenderedTwoView
  split: train
  seed: ${seed}
  num_pairs: 200
  image_size: [240, 320]
val:
  _target_: twoview.data.RenderedTwoView
  split: val
  seed: ${seed}
  num_pairs: 8
  image_size: [240, 320]
test: null
batch_size: 2
num_workers: 0
num_gt_matches: 1024
seed: ${seed}
