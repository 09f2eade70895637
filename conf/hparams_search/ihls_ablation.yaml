# @package _global_
# The IHLS ablation grid (issue #5 §2): python train.py -m hparams_search=ihls_ablation
# Basic-sweeper grid of 4 x 3 x 3 x 4 x 2 = 288 jobs; narrow it on the command line, e.g.
#   python train.py -m hparams_search=ihls_ablation solver.eps=1e-6 solver.backward=implicit
# (a command-line override of a swept key replaces its grid values).
# Summarise the sweep with: python -m twoview.report <hydra.sweep.dir>
optimized_metric: val/auc@5

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      solver.p: 0.25,0.5,0.75,1.0
      solver.eps: 1e-8,1e-6,1e-4
      solver.max_iters: 5,20,100
      model.iterations: 0,1,2,3
      solver.backward: implicit,unrolled
