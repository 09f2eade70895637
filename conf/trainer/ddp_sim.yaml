# DDP simulated on CPU: 2 processes, gloo backend.
defaults:
  - cpu
accelerator: cpu
devices: 2
strategy: ddp_spawn
use_distributed_sampler: true
