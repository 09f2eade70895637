"""trainer=gpu and trainer=ddp compose into the settings the GPU path needs, and Lightning
accepts them as they are (built here with the accelerator swapped to the CPU, the only
thing this machine cannot provide)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from lightning.pytorch.strategies import DDPStrategy
from omegaconf import OmegaConf

import twoview  # noqa: F401  (registers the resolvers the configs use)

CONF = Path(__file__).resolve().parents[2] / "conf"


def _trainer_cfg(option: str) -> dict:
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"trainer={option}", "paths.output_dir=."])
    return OmegaConf.to_container(cfg.trainer, resolve=True)


def test_gpu_trainer_settings():
    cfg = _trainer_cfg("gpu")
    cpu = _trainer_cfg("cpu")
    assert (cfg["accelerator"], cfg["devices"]) == ("gpu", 1)
    # everything but the accelerator is the CPU job's (same epochs, clipping, validation)
    assert {k: v for k, v in cfg.items() if k != "accelerator"} == {
        k: v for k, v in cpu.items() if k != "accelerator"}


def test_ddp_trainer_settings():
    cfg = _trainer_cfg("ddp")
    assert (cfg["accelerator"], cfg["devices"], cfg["strategy"]) == ("gpu", 8, "ddp")
    assert cfg["sync_batchnorm"] is True and cfg["use_distributed_sampler"] is True
    assert cfg["max_epochs"] == _trainer_cfg("cpu")["max_epochs"]


@pytest.mark.parametrize("option", ["gpu", "ddp"])
def test_lightning_accepts_the_settings(option: str, tmp_path):
    cfg = _trainer_cfg(option)
    cfg.update(accelerator="cpu", default_root_dir=str(tmp_path), logger=False)
    trainer = instantiate(cfg)
    assert trainer.max_epochs == cfg["max_epochs"]
    if option == "ddp":
        assert isinstance(trainer.strategy, DDPStrategy)
        assert trainer.world_size == 8
