# @package _global_
# rendered_lg_hard_ihls with global context in g_init: induced set attention across the
# pair's matches after its second and third blocks (twoview.models.InducedSetAttention).
#   python train.py experiment=rendered_lg_hard_ihls_attention [seed=S]
defaults:
  - rendered_lg_hard_ihls

model:
  g_init:
    attention_after: [1, 2]
