# checkpoints/best.ckpt: the best epoch by the monitored metric (what final_eval reads and
# what eval.py ckpt=... and scripts/export_pretrained.py take)
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: ${optimized_metric}
  mode: max
  save_top_k: 1
  enable_version_counter: false
# checkpoints/last.ckpt: the latest epoch, rewritten at the end of every epoch; what
# ckpt_path=last resumes from. A separate callback because Lightning's save_last rewrites
# last.ckpt only when the best checkpoint changes, so a resumed run would repeat epochs.
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
