"""Every config composes, and every _target_ instantiates."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

import twoview  # noqa: F401  (registers the resolvers the configs use)

CONF = Path(__file__).resolve().parents[2] / "conf"
NEEDS_CKPT = {"learned", "dfe", "gradransac"}


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(name: str, overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=name, overrides=overrides, return_hydra_config=True)
    with open_dict(cfg):  # the interpolations Hydra fills in at run time
        cfg.paths.output_dir = "/tmp/twoview-test"
        cfg.paths.root_dir = str(CONF.parent)
    return cfg


@pytest.mark.parametrize("trainer", _options("trainer"))
@pytest.mark.parametrize("logger", _options("logger"))
def test_train_groups_compose(trainer: str, logger: str) -> None:
    cfg = _compose("train", [f"trainer={trainer}", f"logger={logger}"])
    OmegaConf.to_container(cfg.trainer, resolve=True)
    OmegaConf.to_container(cfg.logger, resolve=True)
    assert cfg.trainer._target_ == "lightning.Trainer"


@pytest.mark.parametrize("experiment", _options("experiment") or [None])
def test_experiments_compose(experiment: str | None) -> None:
    if experiment is None:
        pytest.skip("no experiment configs yet")
    cfg = _compose("train", [f"experiment={experiment}"])
    OmegaConf.to_container(cfg.module, resolve=True)


def test_default_train_config_instantiates() -> None:
    cfg = _compose("train", [])
    module = instantiate(cfg.module)
    datamodule = instantiate(cfg.data)
    assert module.head.iterations == cfg.model.iterations
    assert datamodule.hparams.batch_size == cfg.data.batch_size
    for name in ("model_checkpoint", "lr_monitor"):
        instantiate(cfg.callbacks[name])


@pytest.mark.parametrize("estimator", [e for e in _options("estimator") if e not in NEEDS_CKPT])
@pytest.mark.parametrize("bench", [b for b in _options("benchmark") if b.startswith("synthetic")])
def test_eval_groups_instantiate(estimator: str, bench: str) -> None:
    cfg = _compose("eval", [f"estimator={estimator}", f"benchmark={bench}"])
    est = instantiate(cfg.estimator)
    assert est.name == estimator
    dataset = instantiate(cfg.benchmark.dataset)
    assert len(dataset) == 500


def test_learned_estimator_needs_a_checkpoint() -> None:
    cfg = _compose("eval", ["estimator=learned"])
    with pytest.raises(Exception, match="ckpt"):
        instantiate(cfg.estimator)


@pytest.mark.parametrize("module", _options("module"))
def test_module_configs_mirror_their_constructors(module: str) -> None:
    import inspect

    from hydra.utils import get_class

    cfg = OmegaConf.load(CONF / "module" / f"{module}.yaml")
    params = set(inspect.signature(get_class(cfg._target_).__init__).parameters) - {"self"}
    keys = {k for k in cfg if not str(k).startswith("_")}
    assert keys == params, f"config only: {keys - params}; constructor only: {params - keys}"
