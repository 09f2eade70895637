"""Training is reproducible bit for bit for a fixed torch thread count: the runner pins it from
the config (num_threads), whatever OMP_NUM_THREADS the shell sets."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from twoview.errors import UsageError
from twoview.runner import pin_threads

ROOT = Path(__file__).resolve().parents[2]

# two optimizer steps of the default job's module, torch threads pinned by the runner
STEPS = """
import sys, torch, lightning as L
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf
from twoview.runner import pin_threads
with initialize_config_dir(config_dir=sys.argv[1], version_base="1.3"):
    cfg = compose("train", overrides=["data.train.num_pairs=16", "data.batch_size=8",
                                      "num_threads=" + sys.argv[2]])
pin_threads(cfg)
L.seed_everything(cfg.seed, workers=True)
dm = instantiate(cfg.data)
dm.setup("fit")
module = instantiate(cfg.module)
opt = torch.optim.Adam(module.parameters(), lr=cfg.module.lr)
for batch in dm.train_dataloader():
    loss = module._shared_step(batch, "train")[0]
    opt.zero_grad()
    loss.backward()
    opt.step()
    print("loss", float(loss).hex())
params = torch.cat([p.detach().flatten() for p in module.parameters()])
print("threads", torch.get_num_threads(), "params", float(params.double().sum()).hex())
"""


def _steps(num_threads: int, omp: str) -> list[str]:
    env = {**os.environ, "OMP_NUM_THREADS": omp, "MKL_NUM_THREADS": omp,
           "PYTHONWARNINGS": "ignore"}
    out = subprocess.run([sys.executable, "-c", STEPS, str(ROOT / "conf"), str(num_threads)],
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return [line for line in out.stdout.splitlines() if line.startswith(("loss", "threads"))]


def test_pin_threads_sets_torch_threads_from_the_config() -> None:
    before = torch.get_num_threads()
    try:
        pin_threads(OmegaConf.create({"num_threads": 3}))
        assert torch.get_num_threads() == 3
        pin_threads(OmegaConf.create({"num_threads": None}))  # null: left as it is
        assert torch.get_num_threads() == 3
        for bad in (0, -1, "2", True, 1.5):
            with pytest.raises(UsageError, match="num_threads must be a positive integer"):
                pin_threads(OmegaConf.create({"num_threads": bad}))
    finally:
        torch.set_num_threads(before)


def test_both_entry_points_pin_a_fixed_thread_count() -> None:
    for name in ("train", "eval"):
        assert OmegaConf.load(ROOT / "conf" / f"{name}.yaml").num_threads == 2


@pytest.mark.slow
def test_pinned_training_ignores_the_shells_thread_setting() -> None:
    one = _steps(1, omp="1")
    assert len(one) == 3 and one[-1].startswith("threads 1 ")
    assert _steps(1, omp="2") == one  # the shell asks for 2 threads, the config pins 1
