# ScanNet training (LoFTR indices): 640x480, depth png + pose txt for supervision.
#   data.root=data/scannet/train data.index=data/scannet/index   (data/README.md)
_target_: twoview.lit.ImagePairDataModule
# the dataset configs are built in setup(), so the checkpointed hparams stay plain data
_recursive_: false
root: ???  # required: data.root=PATH
index: ???  # required: data.index=PATH
train:
  _target_: twoview.data.ScanNetDataset.from_list
  root: ${data.root}
  index_dir: ${data.index}/scene_data/train
  list_file: ${data.index}/scene_data/train_list/scannet_all.txt
  intrinsics: ${data.index}/intrinsics.npz
  image_size: [480, 640]
val:
  _target_: twoview.data.ScanNetDataset.from_list
  root: ${data.root}
  index_dir: ${data.index}/scene_data/val
  list_file: ${data.index}/scene_data/val_list/scannet_val.txt
  intrinsics: ${data.index}/intrinsics.npz
  image_size: [480, 640]
test: null
batch_size: 2
num_workers: 4
num_gt_matches: 1024
seed: ${seed}
