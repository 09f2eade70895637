# The IHLS layer: sum_n ((gamma_n r_n)^2 + eps)^(p/2), ||f|| = 1
_target_: twoview.models.IHLSSolver
p: 0.5
eps: 1.0e-6
max_iters: 100
tol: 1.0e-6
backward: implicit   # implicit | unrolled
# unrolled only: backpropagate through K steps from the solution (null: every iteration)
unroll_depth: null
learn_p: false
learn_eps: false
warm_start: false
