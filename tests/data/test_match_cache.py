"""Tests for the match cache: builder (shards, manifest, labels, resume, refusal) and dataset."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from twoview.data import RenderedTwoView, SyntheticTwoView, collate_pairs
from twoview.data.match_cache import MatchCacheDataset, read_manifest
from twoview.data.match_cache_build import build_match_cache, label_matches
from twoview.data.rendered_cameras import relative_rotation_deg
from twoview.geometry import sampson_distance

CONFIG = {"matcher": {"name": "stub"}, "dataset": {"split": "test"}}


@pytest.fixture(scope="module")
def rendered() -> RenderedTwoView:
    return RenderedTwoView("test", seed=0, num_pairs=4, image_size=(60, 80),
                           rotation_deg=(5.0, 40.0), textures=["gravel", "coins"])


@pytest.fixture(scope="module")
def built(rendered: RenderedTwoView, stub_matcher: type,
          tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "test"
    build_match_cache(root, rendered, stub_matcher(rendered), CONFIG, shard_size=3, num_gt=64,
                      commit="abc", progress=False)
    return root


def test_manifest_and_shards(built: Path, stub_matcher: type) -> None:
    manifest = read_manifest(built)
    assert manifest["num_pairs"] == 4 and manifest["git_commit"] == "abc"
    assert manifest["tau_schema"] == list(stub_matcher.schema)
    assert manifest["config"]["matcher"] == {"name": "stub"}
    assert manifest["config"]["labels"]["inlier_px"] == 3.0
    assert [(s["start"], s["stop"]) for s in manifest["shards"]] == [(0, 3), (3, 4)]
    for s in manifest["shards"]:
        assert hashlib.sha256((built / s["file"]).read_bytes()).hexdigest() == s["sha256"]


def test_items_have_the_synthetic_keys(built: Path, stub_matcher: type) -> None:
    ds = MatchCacheDataset(built, max_matches=64)
    item = ds[3]
    assert set(SyntheticTwoView("train", num_pairs=1)[0]) <= set(item)
    assert item["pair_id"] == "rendered_test/000003" and item["tau_schema"] == stub_matcher.schema
    assert item["x0"].shape == (64, 2) and item["tau"].shape == (64, 4)  # 24 -> 64 rows
    assert MatchCacheDataset(built, max_matches=16)[3]["x0"].shape == (16, 2)
    assert item["x0_gt"].shape == (64, 2) and int(item["mask"].sum()) == 24
    assert not item["mask"][24:].any() and not item["is_inlier"][24:].any()
    assert ds.tau_width == 4 and len(ds) == 4
    batch = collate_pairs([ds[0], ds[1]])
    assert batch["x0"].shape == (2, 64, 2)


def test_labels_from_depth(built: Path) -> None:
    item = MatchCacheDataset(built, max_matches=64)[1]
    inl = item["is_inlier"][:24]
    assert not inl[:8].any() and inl[8:].float().mean() > 0.9
    assert torch.equal(item["outlier_type"][:24] == 1, ~inl)
    assert (item["err_px"][8:24][inl[8:]] < 3.0).all()
    # the GT fundamental matrix agrees with the inliers and the GT correspondences
    d = sampson_distance(item["x0"][None, 8:24].double(), item["x1"][None, 8:24].double(),
                         item["F_gt"][None].double())[0]
    assert d[inl[8:]].max() < 0.5
    d_gt = sampson_distance(item["x0_gt"][None].double(), item["x1_gt"][None].double(),
                            item["F_gt"][None].double())[0]
    assert d_gt.max() < 1e-2


def test_label_matches_unknown_is_outlier(rendered: RenderedTwoView) -> None:
    item = rendered[0]
    x = torch.tensor([[-50.0, -50.0], [10.0, 10.0]])
    lab = label_matches(item, x, x + 1.0)
    assert not lab["gt_known"][0] and np.isinf(lab["err_px"][0]) and not lab["is_inlier"][0]
    with pytest.raises(ValueError, match="x0, x1"):
        label_matches(item, x, x[:1])


def test_truncation_keeps_most_confident(built: Path) -> None:
    full = MatchCacheDataset(built, max_matches=64)[0]
    cut = MatchCacheDataset(built, max_matches=10)[0]
    conf = full["tau"][:24, 0]
    assert torch.allclose(cut["tau"][:, 0].sort().values, conf.topk(10).values.sort().values)
    assert cut["num_matches"] == 24


def test_resume_rebuilds_only_missing_shards(rendered: RenderedTwoView, stub_matcher: type,
                                             tmp_path: Path) -> None:
    root = tmp_path / "c"
    stub = stub_matcher(rendered)
    build_match_cache(root, rendered, stub, CONFIG, num_pairs=2, shard_size=1, num_gt=64,
                      progress=False)
    assert stub.calls == 2
    (root / read_manifest(root)["shards"][1]["file"]).write_bytes(b"truncated")  # a kill
    build_match_cache(root, rendered, stub, CONFIG, num_pairs=4, shard_size=1, num_gt=64,
                      progress=False)
    assert stub.calls == 2 + 3  # shard 1 rebuilt, 2 and 3 new, shard 0 kept
    assert len(MatchCacheDataset(root)) == 4


def test_refuses_another_config(rendered: RenderedTwoView, built: Path,
                                stub_matcher: type) -> None:
    other = {**CONFIG, "matcher": {"name": "stub", "max_keypoints": 5}}
    with pytest.raises(ValueError, match=r"another configuration \(differs in "
                                         r"matcher.max_keypoints\)"):
        build_match_cache(built, rendered, stub_matcher(rendered), other, shard_size=3,
                          num_gt=64, progress=False)
    with pytest.raises(ValueError, match="labels.inlier_px"):
        build_match_cache(built, rendered, stub_matcher(rendered), CONFIG, shard_size=3,
                          num_gt=64, inlier_px=2.0, progress=False)


def test_missing_cache_names_the_builder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="build_match_cache.py"):
        MatchCacheDataset(tmp_path / "nothing")


def test_checksum_and_size_checks(built: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="holds 4 finished pairs, 9 asked"):
        MatchCacheDataset(built, num_pairs=9)
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in built.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    shard = read_manifest(copy)["shards"][0]["file"]
    data = bytearray((copy / shard).read_bytes())
    data[-30] ^= 0xFF
    (copy / shard).write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256 differs"):
        MatchCacheDataset(copy)[0]


def test_orbit_rotations_and_textures() -> None:
    ds = RenderedTwoView("val", num_pairs=30, image_size=(48, 64), rotation_deg=(5.0, 60.0),
                         textures=["clock", "coins"])
    angles = [relative_rotation_deg(*ds.scene(i)[3:]) for i in range(30)]
    assert min(angles) >= 5.0 and max(angles) <= 60.0 and max(angles) > 30.0
    assert {int(t) for i in range(5) for t in ds.scene(i)[0].texture} <= {14, 10}
    with pytest.raises(ValueError, match="textures"):
        RenderedTwoView("val", textures=["nope"])
    with pytest.raises(ValueError, match="rotation_deg"):
        RenderedTwoView("val", rotation_deg=(30.0, 10.0))


def test_rendered_photo_textures_are_disjoint() -> None:
    import yaml

    conf = yaml.safe_load((Path(__file__).resolve().parents[2] / "conf" / "data"
                           / "rendered_photo.yaml").read_text())
    train, val, test = (set(conf[s]["textures"]) for s in ("train", "val", "test"))
    assert train == val and not train & test and len(test) >= 4
    assert json.dumps(conf["test"]["image_size"]) == "[480, 640]"


def test_parallel_workers_build_the_same_cache(rendered: RenderedTwoView, built: Path,
                                               stub_matcher: type, tmp_path: Path) -> None:
    root = tmp_path / "parallel"
    manifest = build_match_cache(root, rendered, stub_matcher(rendered), CONFIG, shard_size=1,
                                 num_gt=64, progress=False, workers=2)
    assert [(s["start"], s["stop"]) for s in manifest["shards"]] == [(i, i + 1) for i in range(4)]
    assert read_manifest(root)["shards"] == manifest["shards"]
    assert manifest["tau_schema"] == list(stub_matcher.schema)
    serial, parallel = MatchCacheDataset(built), MatchCacheDataset(root)
    assert len(parallel) == len(serial) == 4
    for i in range(4):  # tau is the stub's random draw per call; the matches and labels agree
        a, b = serial[i], parallel[i]
        assert a["pair_id"] == b["pair_id"]
        for key in ("x0", "x1", "is_inlier", "x0_gt", "K0", "T_0to1"):
            assert torch.equal(torch.as_tensor(a[key]), torch.as_tensor(b[key])), key


def test_workers_must_be_positive(rendered: RenderedTwoView, stub_matcher: type,
                                  tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="workers"):
        build_match_cache(tmp_path / "c", rendered, stub_matcher(rendered), CONFIG,
                          progress=False, workers=0)
