# python eval.py benchmark=<name> estimator=<name> [ckpt=PATH]
defaults:
  - _self_
  - benchmark: synthetic_hard
  - estimator: magsac
  - matcher: sift
  - data: paths
  # training-side groups, unused here, so that one experiment file serves both train.py and
  # eval.py (python eval.py experiment=megadepth_ihls ckpt=PATH)
  - solver: ihls
  - model: ihls_head
  - loss: twg
  - match_loss: loftr
  - module: null
  - trainer: null
  - stage: null
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
seed: 0
# torch's intra-op CPU threads (torch.set_num_threads). Results are bit-for-bit
# reproducible for a fixed value; another value gives another, equally valid, run.
# null: torch's default, which follows OMP_NUM_THREADS or the core count.
num_threads: 2
# checkpoint of a trained GeometryHeadModule, needed by estimator=learned
ckpt: null
progress: true
# pairs per estimate_batch call: the learned estimator runs them together (same poses as
# one at a time); per-pair estimators loop over them
batch_size: 32
# image benchmarks (scannet1500, megadepth1500): data.root and data.index (conf/data/paths);
# see data/README.md. Synthetic benchmarks ignore data and matcher.

# one run, many estimators on the same pairs:
#   python eval.py "compare=[ransac,magsac,ihls,dfe]" +checkpoints.dfe=PATH
# on `benchmark`, or on several: compare_benchmarks=[synthetic_easy,synthetic_hard]
compare: null
compare_benchmarks: null
checkpoints: {}
