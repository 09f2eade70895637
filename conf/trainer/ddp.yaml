# 8 GPUs, one process each; batch_size in data is per device.
defaults:
  - cpu
accelerator: gpu
devices: 8
strategy: ddp
sync_batchnorm: true
use_distributed_sampler: true
