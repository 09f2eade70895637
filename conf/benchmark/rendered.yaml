# Rendered textured rooms (twoview.data.RenderedTwoView): 50 test pairs at 320x240 with exact
# depth and pose, matches from the `matcher` group. Needs no data on disk.
#   python eval.py benchmark=rendered matcher=sift estimator=magsac_px
name: rendered
dataset:
  _target_: twoview.data.MatchedPairs
  dataset:
    _target_: twoview.data.RenderedTwoView
    split: test
    seed: 0
    num_pairs: 50
  matcher: ${matcher}
max_pairs: null
