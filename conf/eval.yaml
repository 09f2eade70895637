# python eval.py benchmark=<name> estimator=<name> [ckpt=PATH]
defaults:
  - _self_
  - benchmark: synthetic_hard
  - estimator: magsac
  - matcher: sift
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
seed: 0
# checkpoint of a trained GeometryHeadModule, needed by estimator=learned
ckpt: null
progress: true
# image benchmarks (scannet1500, megadepth1500): dataset root and index folder
# (index null: look in root); see data/README.md. Synthetic benchmarks ignore data and matcher.
data:
  root: null
  index: null

# one run, many estimators on the same pairs:
#   python eval.py "compare=[ransac,magsac,ihls,dfe]" +checkpoints.dfe=PATH
compare: null
compare_benchmarks: [synthetic_easy, synthetic_hard]
checkpoints: {}
