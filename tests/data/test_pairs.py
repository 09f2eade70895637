"""CalibratedPairs (benchmark=pairs): the npz / JSON / CSV pairs files, their checks, the
filters, the frame of keypoints and K through MatchedPairs, and the match cache."""

from __future__ import annotations

import csv
import inspect
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from twoview.data import CalibratedPairs, MatchedPairs
from twoview.data.pairs_file import read_pairs_file, rotation_deg
from twoview.models.matchers import Matches

REPO = Path(__file__).resolve().parents[2]
REAL_PAIRS = REPO / ".." / "shared" / "data" / "real_pairs"
H, W = 48, 64


def _rot(axis: int, deg: float) -> np.ndarray:
    a, (i, j) = np.radians(deg), [(1, 2), (0, 2), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = np.cos(a)
    R[i, j], R[j, i] = -np.sin(a), np.sin(a)
    return R


def _pairs(n: int = 4) -> dict:
    """n pairs over n + 1 random images; rotations 4, 8, 12, ... degrees; 2 scenes."""
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        T[k, :3, :3] = _rot(k % 3, 4.0 * (k + 1))
        T[k, :3, 3] = [1.0, 0.2 * k, 0.1]
    K = np.array([[50.0, 0, 31.5], [0, 52.0, 23.5], [0, 0, 1]])
    return {"im0": np.array([f"s{k % 2}/{k}.png" for k in range(n)]),
            "im1": np.array([f"s{k % 2}/{k + 1}.png" for k in range(n)]),
            "K0": np.tile(K, (n, 1, 1)), "K1": np.tile(K * [[1.1], [1.1], [1]], (n, 1, 1)),
            "T_0to1": T, "scene": np.array([f"s{k % 2}" for k in range(n)])}


def _write(root: Path, pairs: dict, fmt: str = "npz", name: str = "pairs") -> Path:
    """Images for ``pairs`` (random texture, one per name) and the pairs file."""
    rng = np.random.default_rng(len(str(root)))
    for rel in {*pairs["im0"].tolist(), *pairs["im1"].tolist()}:
        (root / "images" / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "images" / rel), rng.integers(0, 255, (H, W), dtype=np.uint8))
    path = root / f"{name}.{fmt}"
    n = len(pairs["im0"])
    if fmt == "npz":
        np.savez(path, **pairs, extra=np.arange(n))
    elif fmt == "json":
        rows = [{"im0": str(pairs["im0"][k]), "im1": str(pairs["im1"][k]),
                 "K0": [pairs["K0"][k][0, 0], pairs["K0"][k][1, 1], pairs["K0"][k][0, 2],
                        pairs["K0"][k][1, 2]],  # fx, fy, cx, cy
                 "K1": pairs["K1"][k].tolist(), "T_0to1": pairs["T_0to1"][k].ravel().tolist(),
                 "scene": str(pairs["scene"][k]), "note": "ignored"} for k in range(n)]
        path.write_text(json.dumps(rows))
    else:
        with open(path, "w", newline="") as fh:
            out = csv.writer(fh)
            out.writerow(["im0", "im1", "K0", "K1", "T_0to1", "scene", "note"])
            for k in range(n):
                K0 = pairs["K0"][k]
                fx_fy_cx_cy = [float(K0[0, 0]), float(K0[1, 1]), float(K0[0, 2]), float(K0[1, 2])]
                out.writerow([pairs["im0"][k], pairs["im1"][k], " ".join(map(repr, fx_fy_cx_cy)),
                              " ".join(map(repr, pairs["K1"][k].ravel().tolist())),
                              " ".join(map(repr, pairs["T_0to1"][k].ravel().tolist())),
                              pairs["scene"][k], "ignored"])
    return path


@pytest.mark.parametrize("fmt", ["npz", "json", "csv"])
def test_formats_read_the_same_pairs(tmp_path: Path, fmt: str) -> None:
    pairs = _pairs()
    _write(tmp_path, pairs, fmt)
    ds = CalibratedPairs(tmp_path)  # the folder's single pairs file
    assert ds.pairs_path.name == f"pairs.{fmt}" and len(ds) == 4
    for key in ("K0", "K1", "T_0to1"):
        np.testing.assert_array_equal(getattr(ds, key), pairs[key])
    item = ds[1]
    assert item["image0"].shape == (1, H, W) and item["image0"].dtype == torch.float32
    assert item["scene"] == "s1" and item["pair_id"].startswith("s1/1.png|s1/2.png#")
    assert item["image_size1"].tolist() == [H, W] and item["scale0"].tolist() == [1.0, 1.0]
    np.testing.assert_allclose(item["rot_deg"], 8.0, atol=1e-9)
    np.testing.assert_allclose(item["T_1to0"].numpy() @ item["T_0to1"].numpy(), np.eye(4),
                               atol=1e-6)


def test_which_pairs_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no pairs file"):
        CalibratedPairs(tmp_path)
    _write(tmp_path, _pairs(), "npz")
    _write(tmp_path, _pairs(2), "csv")
    with pytest.raises(ValueError, match=r"several pairs files \(pairs.npz, pairs.csv\)"):
        CalibratedPairs(tmp_path)
    assert len(CalibratedPairs(tmp_path, pairs_file="pairs.csv")) == 2
    _write(tmp_path, _pairs(3), "npz", name="wide")
    assert len(CalibratedPairs(tmp_path, pairs_file=tmp_path / "wide.npz")) == 3
    with pytest.raises(FileNotFoundError, match="pairs file not found"):
        CalibratedPairs(tmp_path, pairs_file="nope.npz")
    with pytest.raises(FileNotFoundError, match="set data.root=DIR"):
        CalibratedPairs(None)


def _edit(key: str, value) -> dict:
    pairs = _pairs()
    pairs[key] = value(pairs[key].copy()) if callable(value) else value
    return pairs


def _set(index: tuple, v: float):
    def f(a: np.ndarray) -> np.ndarray:
        a[index] = v
        return a
    return f


BAD = {
    "missing key": (lambda p: {k: v for k, v in p.items() if k != "K1"}, "missing key 'K1'"),
    "empty file": (lambda p: {k: v[:0] for k, v in p.items()}, "no pairs"),
    "lengths": (lambda p: {**p, "K1": p["K1"][:3]}, "'K1' has 3 rows, 'im0' has 4"),
    "K not 3x3": (lambda p: {**p, "K0": p["K0"][:, :2]}, r"'K0' must be \(N, 3, 3\)"),
    "focal": (lambda p: _edit("K0", _set((2, 1, 1), -5.0)),
              r"pair 2 \(s0/2.png, s0/3.png\): K0 has a non-positive focal length"),
    "K form": (lambda p: _edit("K1", _set((0, 2, 0), 0.1)), "K1 is not an intrinsic matrix"),
    "R": (lambda p: _edit("T_0to1", _set((1, 0, 1), 0.3)), "R is not orthonormal"),
    "det": (lambda p: _edit("T_0to1", lambda T: T * [[[1], [1], [-1], [1]]]),
            "det R is not 1"),
    "last row": (lambda p: _edit("T_0to1", _set((3, 3, 0), 1.0)),
                 "pair 3 .*last row is not 0 0 0 1"),
    "absolute": (lambda p: _edit("im0", lambda a: np.array(["/abs.png", *a[1:]])),
                 "im0 must be a non-empty path relative"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_a_one_line_error_naming_the_file(tmp_path: Path, case: str) -> None:
    make, message = BAD[case]
    pairs = make(_pairs())
    path = tmp_path / "pairs.npz"
    np.savez(path, **pairs)
    with pytest.raises(ValueError, match=message) as err:
        read_pairs_file(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_bad_hand_written_files(tmp_path: Path) -> None:
    pairs = _pairs(2)
    _write(tmp_path, pairs, "json")
    rows = json.loads((tmp_path / "pairs.json").read_text())
    rows[1]["K0"] = [1, 2, 3]
    (tmp_path / "pairs.json").write_text(json.dumps(rows))
    with pytest.raises(ValueError, match="pair 1: K0 must be fx, fy, cx, cy or 3x3"):
        CalibratedPairs(tmp_path)
    (tmp_path / "pairs.json").write_text("[]")
    with pytest.raises(ValueError, match="pairs.json: no pairs"):
        CalibratedPairs(tmp_path)
    (tmp_path / "pairs.json").unlink()
    (tmp_path / "pairs.csv").write_text("im0,im1,K0,T_0to1\na.png,b.png,1 1 1 1,1\n")
    with pytest.raises(ValueError, match="pairs.csv: the header lacks column.s. K1"):
        CalibratedPairs(tmp_path)


def test_missing_and_unreadable_images(tmp_path: Path) -> None:
    _write(tmp_path, _pairs())
    (tmp_path / "images" / "s1" / "3.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"pair 3: image not found: .*s1/3.png"):
        CalibratedPairs(tmp_path)
    assert len(CalibratedPairs(tmp_path, scenes=["s0"])) == 2  # only the selected pairs
    (tmp_path / "images" / "s0" / "2.png").write_bytes(b"not an image")
    ds = CalibratedPairs(tmp_path, scenes=["s0"])
    with pytest.raises(ValueError, match="s0/2.png: not an image OpenCV can read"):
        ds[1]


def test_principal_point_outside_the_image_means_K_of_another_resolution(tmp_path) -> None:
    _write(tmp_path, _edit("K1", lambda K: K * [[2], [2], [1]]))  # K of a 2x larger image
    with pytest.raises(ValueError, match=r"principal point .* of K1 lies outside its 64x48"):
        CalibratedPairs(tmp_path)[0]


def test_filters_and_seeded_subsample(tmp_path: Path) -> None:
    pairs = _pairs(12)  # rotations 4, 8, ..., 48 degrees
    _write(tmp_path, pairs)
    ds = CalibratedPairs(tmp_path, scenes=["s1"], min_rot_deg=10, max_rot_deg=41)
    assert ds.rows.tolist() == [3, 5, 7, 9]  # s1 = odd rows; 16, 24, 32, 40 degrees
    np.testing.assert_allclose(ds.rot_deg, rotation_deg(pairs["T_0to1"]))
    one = CalibratedPairs(tmp_path, scenes="s0")
    assert set(one.scene[one.rows]) == {"s0"}
    sub = CalibratedPairs(tmp_path, min_rot_deg=10, max_pairs=4, seed=3)
    assert sub.rows.tolist() == CalibratedPairs(tmp_path, min_rot_deg=10, max_pairs=4,
                                                seed=3).rows.tolist()
    assert len(sub) == 4 and sorted(sub.rows) == sub.rows.tolist() and (sub.rows >= 2).all()
    others = {tuple(CalibratedPairs(tmp_path, max_pairs=4, seed=s).rows) for s in range(5)}
    assert len(others) > 1
    assert len(CalibratedPairs(tmp_path, max_pairs=100)) == 12
    np.savez(tmp_path / "pairs.npz", **pairs, rot_deg=np.arange(12.0))  # rot_deg wins
    assert CalibratedPairs(tmp_path, max_rot_deg=2.5).rows.tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match=r"unknown scene\(s\) \['s7'\]"):
        CalibratedPairs(tmp_path, scenes=["s7"])
    with pytest.raises(ValueError, match="no pair left of 12 after the filters"):
        CalibratedPairs(tmp_path, min_rot_deg=50)
    with pytest.raises(ValueError, match=r"min_rot_deg \(9\) > max_rot_deg \(5\)"):
        CalibratedPairs(tmp_path, min_rot_deg=9, max_rot_deg=5)


class ProjectingMatcher:
    """Matches of a pair with known geometry: 3D points projected with the pair's K and T
    into the images it is given, after a check that these are at their stored size."""

    def __init__(self, K0: np.ndarray, K1: np.ndarray, T: np.ndarray) -> None:
        rng = np.random.default_rng(0)
        X0 = np.c_[rng.uniform(-1, 1, (40, 2)), rng.uniform(4, 6, 40)]
        X1 = X0 @ T[:3, :3].T + T[:3, 3]
        self.k0 = (X0 / X0[:, 2:]) @ K0.T
        self.k1 = (X1 / X1[:, 2:]) @ K1.T
        self.calls = 0

    def __call__(self, image0, image1, mask0=None, mask1=None) -> Matches:
        assert image0.shape[-2:] == (H, W) and image1.shape[-2:] == (H, W)
        self.calls += 1
        k0, k1 = (torch.tensor(k[:, :2], dtype=torch.float32) for k in (self.k0, self.k1))
        return Matches(k0, k1, torch.zeros(len(k0), dtype=torch.int64), torch.rand(len(k0), 4))

    def __repr__(self) -> str:
        return "ProjectingMatcher()"


def _epipolar_px(item: dict) -> np.ndarray:
    """(M,) distances in pixels of each match's x1 to the GT epipolar line of its x0."""
    K0, K1, T = (item[k].double().numpy() for k in ("K0", "K1", "T_0to1"))
    t = T[:3, 3]
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ T[:3, :3]
    F = np.linalg.inv(K1).T @ E @ np.linalg.inv(K0)
    n = int(item["mask"].sum())
    x0 = np.c_[item["x0"][:n].double().numpy(), np.ones(n)]
    x1 = np.c_[item["x1"][:n].double().numpy(), np.ones(n)]
    lines = x0 @ F.T
    return np.abs((x1 * lines).sum(1)) / np.linalg.norm(lines[:, :2], axis=1)


def test_keypoints_and_K_share_the_stored_image_frame(tmp_path: Path) -> None:
    pairs = _pairs(1)
    _write(tmp_path, pairs)
    matcher = ProjectingMatcher(pairs["K0"][0], pairs["K1"][0], pairs["T_0to1"][0])
    item = MatchedPairs(CalibratedPairs(tmp_path), matcher, max_matches=64)[0]
    np.testing.assert_allclose(item["K0"].double().numpy(), pairs["K0"][0], rtol=1e-6)
    dist = _epipolar_px(item)
    assert dist.size == 40 and dist.max() < 1e-3


@pytest.mark.slow
def test_lightglue_detecting_at_another_size_returns_keypoints_in_the_frame_of_K(
        tmp_path: Path) -> None:
    from twoview.data import RenderedTwoView
    from twoview.models.matchers import LightGlueMatcher

    rendered = RenderedTwoView("test", num_pairs=1, rotation_deg=(10, 20))
    item = rendered[0]
    _, K0, K1, T0, T1 = rendered.scene(0)
    for view in (0, 1):
        image = (item[f"image{view}"][0].numpy() * 255).round().astype(np.uint8)
        (tmp_path / "images").mkdir(exist_ok=True)
        cv2.imwrite(str(tmp_path / "images" / f"{view}.png"), image)
    np.savez(tmp_path / "pairs.npz", im0=["0.png"], im1=["1.png"], K0=K0[None], K1=K1[None],
             T_0to1=(T1 @ np.linalg.inv(T0))[None])
    ds = CalibratedPairs(tmp_path)
    for size in (160, 480, None):  # detection at half, double and the stored size (320 px)
        matcher = LightGlueMatcher("aliked", max_keypoints=512, image_size=size)
        dist = _epipolar_px(MatchedPairs(ds, matcher)[0])
        assert dist.size > 50 and np.median(dist) < 1.0, (size, np.median(dist))


def test_match_cache_keys_pairs_by_image_content(tmp_path: Path) -> None:
    pairs = _pairs(2)
    matcher = ProjectingMatcher(pairs["K0"][0], pairs["K1"][0], pairs["T_0to1"][0])
    cache = tmp_path / "cache"
    _write(tmp_path / "a", pairs)
    for _ in range(2):  # a rerun: matched once
        list(MatchedPairs(CalibratedPairs(tmp_path / "a"), matcher, cache_dir=cache))
    assert matcher.calls == 2
    _write(tmp_path / "other", pairs)  # same names, other images: matched again
    b = list(MatchedPairs(CalibratedPairs(tmp_path / "other"), matcher, cache_dir=cache))
    assert matcher.calls == 4
    cv2.imwrite(str(tmp_path / "a" / "images" / "s0/0.png"), np.zeros((H, W), np.uint8))
    a = list(MatchedPairs(CalibratedPairs(tmp_path / "a"), matcher, cache_dir=cache))
    assert matcher.calls == 5  # the changed pair only
    assert a[1]["pair_id"] != b[1]["pair_id"]
    assert a[1]["pair_id"].split("#")[0] == b[1]["pair_id"].split("#")[0] == "s1/1.png|s1/2.png"


def test_config_mirrors_the_constructor_and_builds(tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=[
            "benchmark=pairs", f"data.root={tmp_path}", "benchmark.max_pairs=2",
            "benchmark.scenes=[s0,s1]", "benchmark.max_rot_deg=30", "matcher=sift"])
    node = OmegaConf.to_container(cfg.benchmark.dataset.dataset, resolve=True)
    defaults = {n: p.default for n, p in inspect.signature(CalibratedPairs).parameters.items()}
    raw = OmegaConf.load(REPO / "conf" / "benchmark" / "pairs.yaml")
    for key in ("pairs_file", "scenes", "min_rot_deg", "max_rot_deg", "max_pairs", "seed",
                "name"):
        assert raw[key] == defaults[key], key
    assert raw.dataset.dataset.image_dir == defaults["image_dir"]
    assert node["max_pairs"] == 2 and node["scenes"] == ["s0", "s1"] and node["max_rot_deg"] == 30
    _write(tmp_path, _pairs(6))
    dataset = instantiate(cfg.benchmark.dataset)
    assert len(dataset) == 2 and dataset.name == "pairs"
    assert (dataset.dataset.rot_deg[dataset.dataset.rows] <= 30).all()


@pytest.mark.skipif(not (REAL_PAIRS / "strecha_dev").is_dir(),
                    reason=f"real pairs not found at {REAL_PAIRS / 'strecha_dev'}")
@pytest.mark.parametrize("pairs_file", ["pairs.npz", "pairs_wide.npz"])
def test_real_pairs_load_and_validate(pairs_file: str) -> None:
    root = REAL_PAIRS / "strecha_dev"
    data = read_pairs_file(root / pairs_file)  # every K and T validated
    ds = CalibratedPairs(root, pairs_file=pairs_file)  # every image present
    assert len(ds) == len(data["im0"]) > 30
    np.testing.assert_allclose(rotation_deg(data["T_0to1"]), data["rot_deg"], atol=1e-6)
    assert set(ds.scene) == {"entry-P10", "fountain-P11"}
