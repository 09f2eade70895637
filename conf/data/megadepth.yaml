# MegaDepth training (LoFTR indices): longer side 840, padded squares, depth for supervision.
#   data.root=data/megadepth/train data.index=data/megadepth/index   (data/README.md)
_target_: twoview.lit.ImagePairDataModule
# the dataset configs are built in setup(), so the checkpointed hparams stay plain data
_recursive_: false
root: ???  # required: data.root=PATH
index: ???  # required: data.index=PATH
train:
  _target_: twoview.data.MegaDepthDataset.from_list
  root: ${data.root}
  index_dir: ${data.index}/scene_info_0.1_0.7
  list_file: ${data.index}/trainvaltest_list/train_list.txt
  image_size: 840
  load_depth: true
val:
  _target_: twoview.data.MegaDepthDataset.from_list
  root: ${data.root}
  index_dir: ${data.index}/scene_info_val_1500
  list_file: ${data.index}/trainvaltest_list/val_list.txt
  image_size: 840
  load_depth: true
test: null
batch_size: 2
num_workers: 4
num_gt_matches: 1024
seed: ${seed}
