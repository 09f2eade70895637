# Offline unless the user sets WANDB_MODE=online (and a key): never hangs without network.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  project: twoview
  name: ${task_name}
  offline: ${twoview_wandb_offline:}
  log_model: false
