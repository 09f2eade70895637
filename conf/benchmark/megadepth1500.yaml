# MegaDepth-1500 (LoFTR protocol): 1500 pairs of 5 scene infos, grayscale, longer side 840,
# sides floored to a multiple of 8, zero-padded to 840x840 (the matcher gets the masks);
# matches from the `matcher` group. Protocol fixed here, never tuned on test.
#   python eval.py benchmark=megadepth1500 data.root=PATH data.index=PATH matcher=sift
# data.root holds Undistorted_SfM/; data.index (null: data.root) holds
# megadepth_test_1500.txt and the scene infos (data/README.md).
name: megadepth1500
dataset:
  _target_: twoview.data.MatchedPairs
  dataset:
    _target_: twoview.data.MegaDepth1500
    root: ${data.root}
    index: ${data.index}
    list_file: megadepth_test_1500.txt
    image_size: 840
    divisible_by: 8
  matcher: ${matcher}
  max_matches: 4096
  border_px: 0
  # match once per pair: in memory for this run, on disk (data.match_cache) across runs
  cache: true
  cache_dir: ${oc.select:data.match_cache,null}
max_pairs: null
