"""Validation scores the deployed pipeline: the same estimator as eval.py estimator=learned."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.estimators import LearnedEstimator, build
from twoview.evaluation import pair_errors
from twoview.lit import GeometryHeadModule
from twoview.metrics import pose_auc

CONF = Path(__file__).resolve().parents[2] / "conf"


def _module(**kwargs) -> GeometryHeadModule:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "model.g_init.widths=[8]", "model.g_ref.widths=[8]", "model/start=eight_point"])
    torch.manual_seed(0)
    return GeometryHeadModule(model=cfg.module.model, loss=cfg.module.loss, **kwargs)


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=4, num_matches=(96, 160))
    return {**collate_pairs([ds[i] for i in range(4)]), "pair_id": [f"p{i}" for i in range(4)]}


def _validate(module: GeometryHeadModule, batch: dict) -> dict:
    logged: dict = {}
    module.log = lambda name, value, **_: logged.__setitem__(name, float(value))
    module.eval()
    with torch.no_grad():
        module.validation_step(batch, 0)
    module.on_validation_epoch_end()
    return logged


def test_val_auc_is_the_deployed_estimators(tmp_path: Path, batch: dict,
                                            save_checkpoint) -> None:
    module = _module()
    logged = _validate(module, batch)
    est = build("learned", ckpt=str(save_checkpoint(module, tmp_path / "h.ckpt")))
    deployed = module.deployed_estimator()
    assert isinstance(deployed, LearnedEstimator) and deployed.head is module.head
    assert deployed.settings() == est.settings()
    errors = [max(pair_errors(r, batch["T_0to1"][i])) for i, r in
              enumerate(est.estimate_batch(batch))]
    auc = pose_auc(np.array(errors), (5, 10, 20))
    for k in (5, 10, 20):
        assert logged[f"val/auc@{k}"] == pytest.approx(auc[k], abs=1e-9)
    assert {f"val/head_auc@{k}" for k in (5, 10, 20)} <= logged.keys()


def test_the_modules_estimator_knobs_reach_validation(batch: dict) -> None:
    module = _module(estimator={"schedule": ["ihls"], "start": "head"})
    assert module.deployed_estimator().settings()["schedule"] == ["ihls"]
    assert module.deployed_estimator().start_module is module.head.start
    logged = _validate(module, batch)
    assert 0.0 <= logged["val/auc@5"] <= 1.0
    with pytest.raises(TypeError):
        _module(estimator={"eval_iterations": 3}).deployed_estimator()
