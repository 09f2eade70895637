# @package _global_
# The one-at-a-time IHLS ablation (issue #26): every point of conf/ablation, i.e. the default
# job and one line per knob through it, each line changing one knob:
#   solver.p 0.25 0.75 1.0 1.5 | solver.eps 1e-8 1e-4 1e-2 | solver.max_iters 5 20 |
#   model.iterations 0 1 3 4 | solver.backward unrolled, unrolled truncated at 5 steps |
#   model.use_tau false     (the default job: p 0.5, eps 1e-6, max_iters 100, M 2,
#   implicit, tau on, is the point `default`; no other point repeats it)
#   python train.py -m hparams_search=ihls_ablation_1d               # 17 runs, seed 0
# The grid is +ablation x seed, so the union of the lines is one sweep. Overrides of a swept
# key replace its values: seed=0,1,2 runs every point with 3 seeds, +ablation=default,p_0.25
# only those points. The default point's extra seeds: hparams_search=ihls_ablation_1d_seeds
# into the same hydra.sweep.dir (`make ablations` runs both, then the report).
# Summarise with: python -m twoview.report <hydra.sweep.dir> (ablations.md, knob_*.png).
# The full grid of these knobs (their interactions) is hparams_search=ihls_ablation.
optimized_metric: val/auc@5

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/ablation_1d/${now:%Y-%m-%d_%H-%M-%S_%f}
    # <point>_seed<seed>, e.g. p_0.25_seed0: the runs of the two sweeps of `make ablations`
    # never share a directory (a rerun of a point and seed into the same dir does)
    subdir: ${hydra:runtime.choices.ablation}_seed${seed}
  sweeper:
    params:
      +ablation: >-
        default,p_0.25,p_0.75,p_1.0,p_1.5,eps_1e-8,eps_1e-4,eps_1e-2,max_iters_5,max_iters_20,
        iterations_0,iterations_1,iterations_3,iterations_4,backward_unrolled,
        backward_unrolled_truncated,tau_off
      seed: 0
