# @package _global_
# python train.py debug=fast : one train and one val batch, no final evaluation
trainer:
  fast_dev_run: true
final_eval:
  enabled: false
