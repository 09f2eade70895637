"""What the ablation measures besides the test AUCs (twoview.lit.ablation): the gradient
agreement of the backwards, the run summary of a tiny training run, and that validation's
head AUC is the paper's pipeline."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import open_dict

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.errors import UsageError
from twoview.estimators import LearnedEstimator
from twoview.evaluation import pair_errors
from twoview.lit.ablation import (
    RunSummary,
    compare_backwards,
    gradient_agreement,
    memory_steps_of,
)
from twoview.metrics import pose_auc

CONF = Path(__file__).resolve().parents[2] / "conf"
SMALL = ["model.g_init.widths=[16]", "model.g_ref.widths=[16]"]
TINY_DATA = [
    "data.train.num_pairs=8", "data.val.num_pairs=4", "data.batch_size=4",
    "data.train.num_matches=[64,96]", "data.train.max_matches=96",
    "data.val.num_matches=[64,96]", "data.val.max_matches=96",
]


def _cfg(overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def _batch(n: int = 2, matches: int = 64) -> dict:
    ds = SyntheticTwoView("train", seed=0, num_pairs=n, num_matches=(matches, matches),
                          max_matches=matches)
    return collate_pairs([ds[i] for i in range(n)])


# ------------------------------------------------------------------ gradient agreement
def test_agreement_numbers() -> None:
    ref = {"a.x": torch.tensor([1.0, 0.0]), "b.y": torch.tensor([[0.0, 2.0]])}
    double = {k: 2 * v for k, v in ref.items()}
    out = gradient_agreement(ref, double, groups=["a", "b"])
    assert out["cosine"] == pytest.approx(1.0) and out["norm_ratio"] == pytest.approx(2.0)
    assert out["rel_error"] == pytest.approx(1.0)
    flipped = {"a.x": torch.tensor([1.0, 0.0]), "b.y": torch.tensor([[0.0, -2.0]])}
    out = gradient_agreement(ref, flipped, groups=["a", "b"])
    assert out["cosine"] == pytest.approx(-3 / 5)  # (1 - 4) / 5
    assert out["cosine/a"] == pytest.approx(1.0) and out["cosine/b"] == pytest.approx(-1.0)
    zero = {k: torch.zeros_like(v) for k, v in ref.items()}
    assert math.isnan(gradient_agreement(ref, zero)["cosine"])
    with pytest.raises(ValueError, match="names differ"):
        gradient_agreement(ref, {"a.x": ref["a.x"]})
    with pytest.raises(ValueError, match="shapes"):
        gradient_agreement(ref, {**ref, "a.x": torch.zeros(3)})


def _modules(extra: list[str]) -> dict:
    modules = {}
    state = None
    for variant in ("default", "backward_unrolled", "backward_unrolled_truncated"):
        torch.manual_seed(0)
        module = instantiate(_cfg([*SMALL, "model.iterations=1", *extra,
                                   f"+ablation={variant}"]).module)
        state = state or module.state_dict()
        module.load_state_dict(state)
        modules[variant] = module.train()
    return modules


def test_implicit_and_unrolled_agree_at_convergence() -> None:
    """Solved to convergence the two backwards give one gradient; the truncated unroll (5
    steps from the solution) gives another, and so do both at the job's tolerance."""
    batch = _batch()
    rows = {r["variant"]: r for r in compare_backwards(
        _modules(["solver.tol=1e-12", "solver.max_iters=2000"]), batch, "default")}
    assert rows["default"]["cosine"] == pytest.approx(1.0)
    assert rows["backward_unrolled"]["cosine"] > 1 - 1e-8
    assert rows["backward_unrolled"]["rel_error"] < 1e-4
    assert rows["backward_unrolled_truncated"]["rel_error"] > 1e-3
    losses = [r["loss"] for r in rows.values()]
    assert max(losses) - min(losses) < 1e-9  # one forward, three backwards
    assert rows["default"]["frac_converged"] == 1.0 and rows["default"]["solver_iters"] > 20
    with pytest.raises(UsageError, match="reference"):
        compare_backwards({}, batch, "default")


# ------------------------------------------------------------------ the run summary
def test_memory_steps_spread_over_the_run() -> None:
    assert memory_steps_of(100, 1, 3) == {1, 50, 99}
    assert memory_steps_of(None, 2, 2) == {2, 3}
    assert memory_steps_of(3, 1, 5) == {1, 2, 3, 4, 5}
    assert memory_steps_of(100, 1, 0) == set()


def test_best_epoch_is_the_checkpoints() -> None:
    summary = RunSummary("unused.json", monitor="val/auc@5", mode="max")
    for epoch, value in enumerate([0.2, 0.5, float("nan"), 0.5, 0.4]):
        summary.val_epochs.append({"epoch": epoch, "metrics": {"val/auc@5": value}})
    assert summary.best_epoch()["epoch"] == 1  # the first of equal ones, never nan
    summary.mode = "min"
    assert summary.best_epoch()["epoch"] == 0
    with pytest.raises(UsageError, match="mode"):
        RunSummary("x.json", mode="maximum")
    with pytest.raises(UsageError, match="memory_steps"):
        RunSummary("x.json", memory_steps=-1)


def test_tiny_run_writes_its_summary(tmp_path: Path) -> None:
    from twoview.runner import train

    cfg = _cfg(["+ablation=default", *SMALL, *TINY_DATA, "trainer.max_epochs=2",
                "final_eval.enabled=false", "num_threads=1"])
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path)
        cfg.paths.root_dir = str(CONF.parent)
    train(cfg)
    summary = json.loads((tmp_path / "run_summary.json").read_text())
    cost = summary["cost"]
    # 2 epochs x 2 batches: one warm-up step, two memory steps (the second and the last)
    assert cost["timed_steps"] == 1 and cost["memory_steps"] == 2
    assert cost["step_ms"] > 0 and cost["peak_mib"] > 0.1
    assert cost["train_solver_iters"] > 1 and cost["device"] == "cpu"
    assert [e["epoch"] for e in summary["val_epochs"]] == [0, 1]
    aucs = [e["metrics"]["val/auc@5"] for e in summary["val_epochs"]]
    assert summary["epoch"] == int(np.argmax(aucs))
    for key in ("val/auc@5", "val/auc@20", "val/head_auc@5", "val/head_auc@20",
                "val/solver_iters"):
        assert key in summary["val"], key
    header = next((tmp_path / "csv").rglob("metrics.csv")).read_text().splitlines()[0]
    assert {"cost/step_ms", "cost/peak_mib", "cost/train_solver_iters"} <= set(
        header.split(","))


# ------------------------------------------------------------------ validation pipelines
def test_head_auc_is_the_papers_pipeline() -> None:
    """val/head_auc@k scores what LearnedEstimator(start="head", schedule=["ihls"] * M)
    estimates: the pipeline of the learned@paper rows (up to the float32 F_M the head
    returns in training and validation)."""
    module = instantiate(_cfg([*SMALL, "model/start=eight_point"]).module)
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=4, num_matches=(96, 160))
    batch = {**collate_pairs([ds[i] for i in range(4)]), "pair_id": [f"p{i}" for i in range(4)]}
    logged: dict = {}
    module.log = lambda name, value, **_: logged.__setitem__(name, float(value))
    module.eval()
    with torch.no_grad():
        module.validation_step(batch, 0)
    module.on_validation_epoch_end()
    paper = LearnedEstimator(module.head, start="head",
                             schedule=["ihls"] * module.head.iterations)
    errors = [max(pair_errors(r, batch["T_0to1"][i])) for i, r in
              enumerate(paper.estimate_batch(batch))]
    auc = pose_auc(np.array(errors), (5, 10, 20))
    for k in (5, 10, 20):
        assert logged[f"val/head_auc@{k}"] == pytest.approx(auc[k], abs=1e-6)
