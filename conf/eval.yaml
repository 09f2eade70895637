# python eval.py benchmark=<name> estimator=<name> [ckpt=PATH]
defaults:
  - _self_
  - benchmark: synthetic_hard
  - estimator: magsac
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
seed: 0
# checkpoint of a trained GeometryHeadModule, needed by estimator=learned
ckpt: null
progress: true
