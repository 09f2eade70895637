# @package _global_
# The default job itself (python train.py), the centre of every line of the ablation: it
# changes nothing. Its values: solver.p 0.5, solver.eps 1e-6, solver.max_iters 100,
# model.iterations 2, solver.backward implicit, model.use_tau true (conf/solver/ihls.yaml,
# conf/model/ihls_head.yaml). No other option of this group repeats one of them.
defaults:
  - base/measure

ablation:
  knob: default
  key: null
  value: null
