"""The pose polish: module hyperparameters reach the estimator; validation and eval agree."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.estimators import build
from twoview.geometry import relative_pose_error
from twoview.lit import GeometryHeadModule

CONF = Path(__file__).resolve().parents[2] / "conf"


def _module(**kwargs) -> GeometryHeadModule:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "model.g_init.widths=[8]", "model.g_ref.widths=[8]", "model.init=null"])
    torch.manual_seed(0)
    return GeometryHeadModule(model=cfg.module.model, loss=cfg.module.loss, **kwargs)


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=3, num_matches=(96, 160))
    return collate_pairs([ds[i] for i in range(3)])


def test_checkpoint_polish_settings_reach_the_estimator(tmp_path: Path, save_checkpoint) -> None:
    path = save_checkpoint(_module(polish_iterations=3, polish_kernel_px=2.0), tmp_path / "h.ckpt")
    est = build("learned", ckpt=str(path))
    assert (est.polish_iterations, est.polish_kernel_px) == (3, 2.0)
    est = build("learned", ckpt=str(path), polish_iterations=0)
    assert (est.polish_iterations, est.polish_kernel_px) == (0, 2.0)
    assert _module().hparams.polish_iterations == 10  # the default is on


@pytest.mark.parametrize("iterations", [0, 5])
def test_validation_and_estimator_report_the_same_pose(tmp_path: Path, batch: dict,
                                                       iterations: int, save_checkpoint) -> None:
    module = _module(polish_iterations=iterations)
    module.eval()
    with torch.no_grad():
        err_R, err_t = module.pose_errors(batch, module(batch))
    est = build("learned", ckpt=str(save_checkpoint(module, tmp_path / "h.ckpt")))
    results = est.estimate_batch(batch)
    T = batch["T_0to1"].double()
    for i, r in enumerate(results):
        eR, et = relative_pose_error(torch.from_numpy(r.R)[None], torch.from_numpy(r.t)[None],
                                     T[i : i + 1, :3, :3], T[i : i + 1, :3, 3])
        np.testing.assert_allclose([float(eR), float(et)], [float(err_R[i]), float(err_t[i])],
                                   atol=1e-6)


def test_a_least_squares_polish_checkpoint_stays_least_squares(tmp_path: Path,
                                                               save_checkpoint) -> None:
    path = save_checkpoint(_module(polish_kernel_px=None), tmp_path / "ls.ckpt")
    est = build("learned", ckpt=str(path))
    assert est.polish_kernel_px is None and est.polish_iterations == 10
    assert build("learned", ckpt=str(path), polish_kernel_px=2.0).polish_kernel_px == 2.0
