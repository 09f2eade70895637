# Hard rendered rooms: the pairs of data=rendered_photo (480x640, test textures disjoint
# from train/val) under the conditions that make real matchers fail, with exact ground
# truth (twoview.data.rendered_hard.Hardness; every knob below is a range drawn per pair,
# per view for the photometric ones, and its neutral value switches it off):
#   repeated structure    periodic_prob, period_texels (tiled faces), box_copies
#   low texture           low_texture_prob, low_texture_contrast (plus the sensor noise)
#   illumination change   gain, gamma, vignetting, light_move (a point light that moves)
#   blur / noise / JPEG   blur_sigma, motion_blur_px, noise_std, jpeg_quality
#   wider viewpoint       rotation_deg up to 90, distance_ratio (scale change)
#   occluders             occluders (panels in front of either camera)
# The image pairs of the rendered_lg_hard match cache:
#   python scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo_hard \
#       cache_root=~/.cache/twoview/match_cache/rendered_lg_hard split=train num_pairs=N
# An ablation switches a condition off on every split, e.g. for blur:
#   data.train.hardness.blur_sigma=[0,0] data.val.hardness.blur_sigma=[0,0] data.test.hardness.blur_sigma=[0,0]
_target_: twoview.lit.ImagePairDataModule
_recursive_: false
train:
  _target_: twoview.data.RenderedTwoView
  split: train
  seed: ${seed}
  num_pairs: 2000
  image_size: [480, 640]
  rotation_deg: [5.0, 90.0]
  textures: &train_textures [astronaut, camera, coffee, brick, grass, rocket, moon, text, page, immunohistochemistry]
  hardness: &hardness
    periodic_prob: 0.3
    period_texels: [12.0, 40.0]
    box_copies: [0, 3]
    low_texture_prob: 0.25
    low_texture_contrast: [0.02, 0.08]
    gain: [0.6, 1.4]
    gamma: [0.7, 1.4]
    vignetting: [0.0, 0.5]
    light_move: 2.0
    blur_sigma: [0.0, 1.5]
    motion_blur_px: [0.0, 6.0]
    noise_std: [0.005, 0.03]
    jpeg_quality: [40.0, 90.0]
    distance_ratio: [0.6, 1.6]
    occluders: [0, 3]
val:
  _target_: twoview.data.RenderedTwoView
  split: val
  seed: ${seed}
  num_pairs: 1000
  image_size: [480, 640]
  rotation_deg: [5.0, 90.0]
  textures: *train_textures
  hardness: *hardness
test:
  _target_: twoview.data.RenderedTwoView
  split: test
  seed: ${seed}
  num_pairs: 1000
  image_size: [480, 640]
  rotation_deg: [5.0, 90.0]
  textures: [chelsea, gravel, coins, hubble_deep_field, clock]
  hardness: *hardness
batch_size: 2
num_workers: 0
num_gt_matches: 1024
seed: ${seed}
