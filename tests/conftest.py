"""Suite-wide settings: one torch thread (tiny ops; 2-core CI shared with subprocesses)."""

import os
from collections.abc import Callable
from pathlib import Path

import lightning as L
import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def save_checkpoint() -> Callable[[L.LightningModule, Path], Path]:
    """``save_checkpoint(module, path)`` writes ``module`` as Lightning's checkpoint file, as
    training would (hyper-parameters and state dict), and returns ``path``."""

    def save(module: L.LightningModule, path: Path) -> Path:
        trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)
        trainer.strategy.connect(module)
        trainer.save_checkpoint(path)
        return path

    return save
