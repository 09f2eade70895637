# python train.py [group=option ...] [key=value ...]
# The defaults list is the override order: later entries win, `experiment` last.
defaults:
  - _self_
  - data: synthetic
  - solver: ihls
  - model: ihls_head
  - loss: twg
  - module: geometry_head
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - paths: default
  - hydra: default
  # the CPU default; pick another with experiment=NAME (or experiment=null)
  - experiment: synthetic_cpu
  - hparams_search: null
  - debug: null

task_name: train
seed: 0
# resume: a checkpoint path, or "last" for <output_dir>/checkpoints/last.ckpt
ckpt_path: null
# the value train.py returns (what a sweeper optimises) and the checkpoint monitor
optimized_metric: val/auc@5

# After fit: every estimator on the same pairs, one table (the main job's output).
final_eval:
  enabled: true
  benchmarks: [synthetic_easy, synthetic_hard]
  max_pairs: 200
  estimators: [ransac, magsac, magsac_px, lsq, ihls, learned]
  # checkpoints of other learned estimators to include, e.g. {dfe: PATH}
  checkpoints: {}
