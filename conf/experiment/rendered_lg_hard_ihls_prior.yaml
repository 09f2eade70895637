# @package _global_
# rendered_lg_hard_ihls with the matcher's confidence as g_init's prior: the logit of tau
# channel 0 (g_init's input channel 4), times a learned scale, is added to g_init's output,
# so gamma_0 starts from LightGlue's own ranking and the net learns a correction to it.
#   python train.py experiment=rendered_lg_hard_ihls_prior [seed=S]
defaults:
  - rendered_lg_hard_ihls

model:
  g_init:
    prior_channel: 4
