"""Suite-wide settings: one torch thread (tiny ops; 2-core CI shared with subprocesses)."""

import os

import torch

os.environ.setdefault("WANDB_MODE", "offline")
torch.set_num_threads(1)
