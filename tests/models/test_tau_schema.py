"""Tau schemas: every producer names its channels, heads record theirs and refuse others."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from twoview.data import SYNTHETIC_TAU_SCHEMA, MatchedPairs, SyntheticTwoView, collate_pairs
from twoview.estimators import build
from twoview.lit import GeometryHeadModule
from twoview.models import INIT_CHANNELS, REF_CHANNELS, GeometryHead, IHLSSolver, WeightNet
from twoview.models.baselines import DFEHead
from twoview.models.matchers import LoFTRMatcher, Matches, SIFTMatcher
from twoview.models.matchers.lightglue import tau_schema
from twoview.models.tau_schema import check_tau_schema, resolve_tau_schema

CONF = Path(__file__).resolve().parents[2] / "conf"
LIGHTGLUE = tau_schema("aliked")


def _head(**kwargs) -> GeometryHead:
    torch.manual_seed(0)
    return GeometryHead(WeightNet(INIT_CHANNELS, (8,)), WeightNet(REF_CHANNELS, (8,)),
                        IHLSSolver(max_iters=10), iterations=1, **kwargs)


@pytest.fixture(scope="module")
def batch() -> dict:
    ds = SyntheticTwoView("synthetic_easy", seed=0, num_pairs=2, num_matches=(64, 96))
    return collate_pairs([ds[0], ds[1]])


def test_every_producer_names_four_distinct_channels() -> None:
    schemas = [SYNTHETIC_TAU_SCHEMA, SIFTMatcher.tau_schema, LoFTRMatcher.tau_schema,
               tau_schema("aliked"), tau_schema("disk")]
    for s in schemas:
        assert resolve_tau_schema(s) == s
    assert len(set(schemas)) == len(schemas)  # equal widths, different schemas
    assert SyntheticTwoView("synthetic_easy", num_pairs=1)[0]["tau_schema"] == SYNTHETIC_TAU_SCHEMA
    # the stage configs train heads on LoFTR's tau
    for stage in ("head", "end2end"):
        cfg = OmegaConf.load(CONF / "stage" / f"{stage}.yaml")
        assert tuple(cfg.model.tau_schema) == LoFTRMatcher.tau_schema


def test_head_refuses_other_schemas(batch: dict) -> None:
    head = _head()
    assert head.tau_schema == SYNTHETIC_TAU_SCHEMA  # None: synthetic (old checkpoints too)
    args = [batch[k] for k in ("x0", "x1", "tau", "mask")]
    head(*args, tau_schema=batch["tau_schema"])
    with pytest.raises(ValueError, match="tau schema mismatch") as err:
        head(*args, tau_schema=[LIGHTGLUE, LIGHTGLUE])
    assert "\n" not in str(err.value) and "aliked_lightglue.confidence" in str(err.value)
    with pytest.raises(ValueError, match="tau schema mismatch"):
        head(*args, tau_schema=LIGHTGLUE)
    _head(use_tau=False)(*args, tau_schema=LIGHTGLUE)  # the ablation reads no tau
    lg = _head(tau_schema=list(LIGHTGLUE))
    lg(*args, tau_schema=LIGHTGLUE)
    with pytest.raises(ValueError, match="tau schema mismatch"):
        lg(*args, tau_schema=batch["tau_schema"])
    dfe = DFEHead(WeightNet(INIT_CHANNELS, (8,)), WeightNet(REF_CHANNELS, (8,)), iterations=1)
    with pytest.raises(ValueError, match="tau schema mismatch"):
        dfe(*args, tau_schema=LIGHTGLUE)
    for bad in (("a", "b"), ("a", "a", "b", "c"), "abcd"):
        with pytest.raises(ValueError, match="tau_schema"):
            _head(tau_schema=bad)


def test_learned_estimator_refuses_lightglue_tau(batch: dict) -> None:
    est = build("learned", head=_head())
    assert len(est.estimate_batch(batch)) == 2
    relabelled = dict(batch, tau_schema=[LIGHTGLUE, LIGHTGLUE])
    with pytest.raises(ValueError, match="tau schema mismatch"):
        est.estimate_batch(relabelled)
    check_tau_schema(SYNTHETIC_TAU_SCHEMA, None)  # not stated: not checked


class _FakeMatcher:
    """Fixed matches named with the ALIKED + LightGlue schema."""

    tau_schema = LIGHTGLUE

    def __call__(self, image0, image1, mask0=None, mask1=None) -> Matches:  # noqa: ANN001
        g = torch.Generator().manual_seed(0)
        k = torch.rand(32, 2, generator=g) * 60
        return Matches(k, k + 1, torch.zeros(32, dtype=torch.int64), torch.rand(32, 4),
                       tau_schema=LIGHTGLUE)


def test_matched_pairs_carry_the_matcher_schema() -> None:
    eye = torch.eye(4)
    ds = [{"image0": torch.zeros(64, 64), "image1": torch.zeros(64, 64), "K0": torch.eye(3),
           "K1": torch.eye(3), "T_0to1": eye, "pair_id": "p"}]
    item = MatchedPairs(ds, _FakeMatcher(), max_matches=40)[0]
    assert item["tau_schema"] == LIGHTGLUE
    b = collate_pairs([item, item])
    assert b["tau_schema"] == [LIGHTGLUE, LIGHTGLUE]
    unnamed = _FakeMatcher()
    unnamed.tau_schema = None
    assert "tau_schema" not in MatchedPairs(ds, unnamed, max_matches=40)[0]  # not stated
    m = _FakeMatcher()(None, None)
    assert m.select(m.tau[:, 0] > 0.5).tau_schema == LIGHTGLUE == m.pair(0).tau_schema
    with pytest.raises(ValueError, match="tau_schema"):
        Matches(m.kpts0, m.kpts1, m.batch_idx, m.tau, tau_schema=("a",))


def _module(tau: list[str] | None) -> GeometryHeadModule:
    overrides = ["model.g_init.widths=[8]", "model.g_ref.widths=[8]", "model/start=eight_point"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    model = OmegaConf.to_container(cfg.module.model, resolve=True)
    if tau is not None:
        model["tau_schema"] = tau
    return GeometryHeadModule(model=model, loss=cfg.module.loss)


def test_checkpoints_store_the_schema(tmp_path: Path, batch: dict, save_checkpoint) -> None:
    path = save_checkpoint(_module(list(LIGHTGLUE)), tmp_path / "lg.ckpt")
    hp = torch.load(path, map_location="cpu", weights_only=True)["hyper_parameters"]
    assert tuple(hp["model"]["tau_schema"]) == LIGHTGLUE
    est = build("learned", ckpt=str(path))
    assert est.head.tau_schema == LIGHTGLUE
    with pytest.raises(ValueError, match="tau schema mismatch"):
        est.estimate_batch(batch)  # synthetic tau into a LightGlue head
    # a checkpoint without a schema (written before schemas) reads synthetic tau
    old = save_checkpoint(_module(None), tmp_path / "old.ckpt")
    assert "tau_schema" not in torch.load(old, weights_only=True)["hyper_parameters"]["model"]
    est = build("learned", ckpt=str(old))
    assert est.head.tau_schema == SYNTHETIC_TAU_SCHEMA and len(est.estimate_batch(batch)) == 2
    with pytest.raises(ValueError, match="tau schema mismatch"):
        est.estimate_batch(dict(batch, tau_schema=[LIGHTGLUE, LIGHTGLUE]))
    # training refuses mismatched batches too
    module = _module(list(LIGHTGLUE))
    with pytest.raises(ValueError, match="tau schema mismatch"):
        module(batch)
