# @package _global_
# The extra seeds of the one-at-a-time ablation: the default point at seeds 1 and 2 (seed 0
# is in hparams_search=ihls_ablation_1d), run into the same sweep directory:
#   python train.py -m hparams_search=ihls_ablation_1d hydra.sweep.dir=DIR
#   python train.py -m hparams_search=ihls_ablation_1d_seeds hydra.sweep.dir=DIR
# More points with 3 seeds: +ablation=default,p_0.25 (a command-line override of a swept key
# replaces its values); other seeds: seed=1,2,3,4.
defaults:
  - ihls_ablation_1d

hydra:
  sweeper:
    params:
      +ablation: default
      seed: 1,2
