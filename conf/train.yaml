# python train.py [group=option ...] [key=value ...]
# The default job is what the group defaults below say: the IHLS geometry head (guided
# start, model/start=guided) on embedded synthetic matches, sized for a 2-core CPU, then
# every estimator on synthetic_easy and synthetic_hard (final_eval).
# The defaults list is the override order: later entries win, `experiment` last.
defaults:
  - _self_
  - data: synthetic
  - solver: ihls
  - model: ihls_head
  - loss: twg
  - match_loss: loftr
  - matcher: null
  - module: geometry_head
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - paths: default
  - hydra: default
  # eval-side groups, so one experiment file serves train.py and eval.py
  - benchmark: null
  - estimator: null
  # stage=matcher | head | end2end (the paper's three-stage schedule); null: geometry head
  - stage: null
  # experiment=NAME: a paper row or a CPU twin (conf/experiment), on top of the above
  - experiment: null
  - hparams_search: null
  - debug: null

task_name: train
seed: 0
# torch's intra-op CPU threads (torch.set_num_threads). Results are bit-for-bit
# reproducible for a fixed value; another value gives another, equally valid, run.
# null: torch's default, which follows OMP_NUM_THREADS or the core count.
num_threads: 2
# resume: a checkpoint path, or "last" for <output_dir>/checkpoints/last.ckpt
ckpt_path: null
# a trained checkpoint that eval-side configs (estimator=learned) may point at
ckpt: null
# false: the experiment has nothing to train (a classic estimator): train.py evaluates it
trainable: true
# the value train.py returns (what a sweeper optimises) and the checkpoint monitor
optimized_metric: val/auc@5

# After fit: every estimator on the same pairs, one table (the main job's output).
final_eval:
  enabled: true
  benchmarks: [synthetic_easy, synthetic_hard]
  max_pairs: 200
  # pairs per estimate_batch call (learned estimators batch them; see conf/eval.yaml)
  batch_size: 32
  estimators: [ransac, magsac, magsac_px, poselib, lsq, ihls, learned]
  # checkpoints of other learned estimators to include, e.g. {dfe: PATH}
  checkpoints: {}
