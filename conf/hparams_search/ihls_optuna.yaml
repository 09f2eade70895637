# @package _global_
# Optuna (TPE) search over the IHLS ablation space (issue #5 §2):
#   python train.py -m hparams_search=ihls_optuna [hydra.sweeper.n_trials=N]
# Needs the plugin: pip install hydra-optuna-sweeper (1.3.0 pulls optuna 2.10).
# The grid version without a plugin is hparams_search=ihls_ablation.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: val/auc@5

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    storage: null
    study_name: ihls_ablation
    n_jobs: 1
    direction: maximize
    n_trials: 40
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 10
    params:
      solver.p: interval(0.25, 1.0)
      solver.eps: tag(log, interval(1e-8, 1e-4))
      solver.max_iters: choice(5, 20, 100)
      model.iterations: choice(0, 1, 2, 3)
      solver.backward: choice(implicit, unrolled)
