# Rendered rooms sized for the pretrained matchers (480x640), relative rotations 5-60 deg
# (camera 1 orbits the point camera 0 looks at), with the test textures disjoint from the
# train/val textures (scikit-image's bundled photographs). The image pairs of the LightGlue
# match cache (scripts/build_match_cache.py data=rendered_photo split=...); as a data module
# it also trains the image stages.
_target_: twoview.lit.ImagePairDataModule
_recursive_: false
train:
  _target_: twoview.data.RenderedTwoView
  split: train
  seed: ${seed}
  num_pairs: 2000
  image_size: [480, 640]
  rotation_deg: [5.0, 60.0]
  textures: [astronaut, camera, coffee, brick, grass, rocket, moon, text, page, immunohistochemistry]
val:
  _target_: twoview.data.RenderedTwoView
  split: val
  seed: ${seed}
  num_pairs: 1000
  image_size: [480, 640]
  rotation_deg: [5.0, 60.0]
  textures: [astronaut, camera, coffee, brick, grass, rocket, moon, text, page, immunohistochemistry]
test:
  _target_: twoview.data.RenderedTwoView
  split: test
  seed: ${seed}
  num_pairs: 1000
  image_size: [480, 640]
  rotation_deg: [5.0, 60.0]
  textures: [chelsea, gravel, coins, hubble_deep_field, clock]
batch_size: 2
num_workers: 0
num_gt_matches: 1024
seed: ${seed}
