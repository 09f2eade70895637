# ScanNet-1500 (LoFTR / SuperGlue protocol): 1500 pairs, images resized to 640x480, matches
# from the `matcher` group. Protocol fixed here, never tuned on test.
#   python eval.py benchmark=scannet1500 data.root=PATH [data.index=PATH] matcher=sift
# data.root holds scannet_test_1500/; data.index (null: data.root) holds test.npz and
# intrinsics.npz (data/README.md).
name: scannet1500
dataset:
  _target_: twoview.data.MatchedPairs
  dataset:
    _target_: twoview.data.ScanNet1500
    root: ${data.root}
    index: ${data.index}
    image_size: [480, 640]
  matcher: ${matcher}
  max_matches: 4096
  # no border removal (LoFTR's ScanNet evaluation uses none)
  border_px: 0
  # match once per pair: in memory for this run, on disk (data.match_cache) across runs
  cache: true
  cache_dir: ${oc.select:data.match_cache,null}
max_pairs: null
