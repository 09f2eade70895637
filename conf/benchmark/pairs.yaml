# Your own calibrated pairs: DIR/pairs.npz (or pairs.json / pairs.csv) and DIR/images/
# (twoview.data.pairs has the format). Images keep their stored size, at which K is valid;
# the matcher's image_size sets the detection size and its keypoints come back in
# stored-image pixels. Matches from the `matcher` group.
#   python eval.py benchmark=pairs data.root=DIR matcher=aliked_lightglue "compare=[poselib,magsac_px]"
# Filters (in this order): benchmark.scenes=[a,b], benchmark.min_rot_deg / max_rot_deg (the GT
# rotation, from T_0to1 when the file has no rot_deg), then benchmark.max_pairs: a seeded
# random subsample (benchmark.seed), kept in file order. benchmark.pairs_file=NAME picks a
# file when the folder holds several.
name: pairs
pairs_file: null
scenes: null
min_rot_deg: null
max_rot_deg: null
max_pairs: null
seed: 0
dataset:
  _target_: twoview.data.MatchedPairs
  dataset:
    _target_: twoview.data.CalibratedPairs
    root: ${data.root}
    pairs_file: ${...pairs_file}
    image_dir: images
    scenes: ${...scenes}
    min_rot_deg: ${...min_rot_deg}
    max_rot_deg: ${...max_rot_deg}
    max_pairs: ${...max_pairs}
    seed: ${...seed}
    name: ${...name}
  matcher: ${matcher}
  max_matches: 4096
  border_px: 0
  # match once per pair: in memory for this run, on disk (data.match_cache) across runs
  cache: true
  cache_dir: ${oc.select:data.match_cache,null}
