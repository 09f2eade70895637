# @package _global_
# What every point of the one-at-a-time ablation (conf/ablation/*.yaml) measures on top of
# the default job's training:
# * test: the deployed learned estimator (`learned`) and the paper's pipeline
#   (`learned@paper`: the head's own start and M = model.iterations IHLS steps, no pose
#   step) on every pair of synthetic_hard; no classic rows (they do not depend on the knobs).
#   For the real-matcher benchmark: final_eval.benchmarks=[rendered_lg] experiment=rendered_lg_ihls
# * validation and cost: run_summary.json (twoview.lit.ablation.RunSummary): val/auc@k (the
#   deployed estimator) and val/head_auc@k (the paper's pipeline) of the epoch whose
#   checkpoint is kept, the median training-step time, the peak memory of a step and the
#   mean IHLS iterations per solve.
final_eval:
  benchmarks: [synthetic_hard]
  max_pairs: null
  estimators: [learned, learned@paper]
  checkpoints:
    # knob overrides only: the row gets this run's checkpoint (runner.with_default_checkpoint)
    learned@paper:
      start: head
      schedule: ${twoview_repeat:ihls,${model.iterations}}
callbacks:
  run_summary:
    _target_: twoview.lit.ablation.RunSummary
    path: ${paths.output_dir}/run_summary.json
    monitor: ${optimized_metric}
    mode: max
    warmup_steps: 1
    memory_steps: 2
