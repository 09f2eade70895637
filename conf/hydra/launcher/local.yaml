# Jobs of a multirun one after another in this process (Hydra's basic launcher): CPU
# sweeps, debugging a sweep before sending it to SLURM.
#   python train.py -m hydra/launcher=local hparams_search=ihls_ablation
_target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
