"""MegaDepth loaders on tiny fixtures in LoFTR's exact formats, and on the real index files."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch

from twoview.data import MatchedPairs, MegaDepth1500, MegaDepthDataset
from twoview.data.megadepth import load_scene_info

INDEX = (Path(__file__).resolve().parents[2].parent
         / "shared/data/loftr_index/megadepth_test_1500_scene_info")
SIZES = {"a": (150, 200), "b": (180, 120)}  # stored (H, W) of the two images


def _w2c(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3], _ = cv2.Rodrigues(rng.normal(size=3) * 0.3)
    T[:3, 3] = rng.normal(size=3)
    return T


def _K(h: int, w: int) -> np.ndarray:
    return np.array([[1.2 * w, 0.0, w / 2], [0.0, 1.1 * w, h / 2], [0.0, 0.0, 1.0]])


@pytest.fixture
def megadepth_root(tmp_path: Path) -> Path:
    """A MegaDepth root: one scene info (a pickled dict, as LoFTR's), two jpgs, .h5 depths."""
    images = tmp_path / "Undistorted_SfM/0001/images"
    depths = tmp_path / "phoenix/S6/zl548/MegaDepth_v1/0001/dense0/depths"
    images.mkdir(parents=True)
    depths.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for stem, (h, w) in SIZES.items():
        cv2.imwrite(str(images / f"{stem}.jpg"), rng.integers(0, 256, (h, w), dtype=np.uint8))
        depth = np.tile(np.arange(w, dtype=np.float32), (h, 1)) + 1.0
        with h5py.File(depths / f"{stem}.h5", "w") as f:
            f.create_dataset("depth", data=depth)
    def objects(values: list) -> np.ndarray:  # 1-D object array; image 2 unused: None
        out = np.empty(len(values), dtype=object)
        for k, v in enumerate(values):
            out[k] = v
        return out

    info = {
        "image_paths": objects([f"Undistorted_SfM/0001/images/{s}.jpg" for s in SIZES] + [None]),
        "depth_paths": objects([f"phoenix/S6/zl548/MegaDepth_v1/0001/dense0/depths/{s}.h5"
                                for s in SIZES] + [None]),
        "intrinsics": objects([_K(*SIZES["a"]), _K(*SIZES["b"]), None]),
        "poses": objects([_w2c(0), _w2c(1), None]),
        "pair_infos": [(np.array([0, 1]), 0.3, np.zeros(4)),
                       (np.array([1, 0]), 0.6, np.zeros(4))],
    }
    index = tmp_path / "index"
    index.mkdir()
    with open(index / "0001_0.1_0.7.npz", "wb") as f:
        pickle.dump(info, f, protocol=4)
    (index / "megadepth_test_1500.txt").write_text("0001_0.1_0.7\n")
    return tmp_path


def test_resize_pad_mask_and_K(megadepth_root: Path) -> None:
    ds = MegaDepth1500(megadepth_root, index=megadepth_root / "index")
    assert len(ds) == 2 and ds.name == "megadepth1500"
    item = ds[0]
    assert item["pair_id"] == "0001_0.1_0.7/a-b"
    # a: 200x150 -> longer side 840 -> 840x630 -> multiple of 8 -> 840x624, padded to 840^2
    assert item["image0"].shape == (1, 840, 840) and item["mask0"].shape == (840, 840)
    assert int(item["mask0"].sum()) == 624 * 840 and bool(item["mask0"][:624, :840].all())
    assert float(item["image0"][0, 624:].abs().max()) == 0.0
    jpg = cv2.imread(str(megadepth_root / "Undistorted_SfM/0001/images/a.jpg"), 0)
    want = cv2.resize(jpg, (840, 624)).astype(np.float32) / 255
    torch.testing.assert_close(item["image0"][0, :624], torch.from_numpy(want))
    torch.testing.assert_close(item["scale0"], torch.tensor([200 / 840, 150 / 624]))
    K_a = np.diag([840 / 200, 624 / 150, 1.0]) @ _K(*SIZES["a"])
    torch.testing.assert_close(item["K0"], torch.as_tensor(K_a, dtype=torch.float32))
    # b: 120x180 -> 560x840 (already multiples of 8)
    assert int(item["mask1"].sum()) == 560 * 840 and bool(item["mask1"][:, :560].all())
    torch.testing.assert_close(item["scale1"], torch.tensor([120 / 560, 180 / 840]))
    T = _w2c(1) @ np.linalg.inv(_w2c(0))
    torch.testing.assert_close(item["T_0to1"], torch.as_tensor(T, dtype=torch.float32))
    assert item["overlap"] == pytest.approx(0.3)
    assert ds[1]["pair_id"] == "0001_0.1_0.7/b-a"


def test_depth_is_resized_and_padded_like_the_image(megadepth_root: Path) -> None:
    info = megadepth_root / "index/0001_0.1_0.7.npz"
    ds = MegaDepthDataset(megadepth_root, [info], load_depth=True, image_size=84)
    item = ds[0]
    # a: 200x150 -> 84x63 -> 80x56, padded to 84x84; the depth is its column index + 1
    assert item["depth0"].shape == (84, 84) and int(item["mask0"].sum()) == 56 * 80
    assert float(item["depth0"][:, 80:].abs().max()) == 0.0
    assert float(item["depth0"][56:].abs().max()) == 0.0
    cols = item["depth0"][0, :80].numpy()
    assert cols.min() >= 1.0 and cols.max() <= 200.0 and bool((np.diff(cols) >= 0).all())
    # a 3-D point seen by camera 0 lands where T_0to1 and K1 put it
    X0 = np.array([0.1, -0.2, 3.0, 1.0])
    X1 = item["T_0to1"].double().numpy() @ X0
    np.testing.assert_allclose(X1, _w2c(1) @ np.linalg.inv(_w2c(0)) @ X0, atol=1e-5)


def test_unpadded_and_overlap_filter(megadepth_root: Path) -> None:
    info = megadepth_root / "index/0001_0.1_0.7.npz"
    ds = MegaDepthDataset(megadepth_root, [info], pad=False, min_overlap_score=0.5)
    assert len(ds) == 1
    item = ds[0]
    assert "mask0" not in item and item["image0"].shape == (1, 840, 560)
    assert item["image1"].shape == (1, 624, 840)
    listed = MegaDepthDataset.from_list(megadepth_root, megadepth_root / "index",
                                        "megadepth_test_1500.txt")
    assert len(listed) == 2


def test_missing_data_is_one_clear_error(megadepth_root: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"data\.root.*data/README\.md"):
        MegaDepth1500(None)
    with pytest.raises(FileNotFoundError, match=r"megadepth_test_1500\.txt.*data/README\.md"):
        MegaDepth1500(megadepth_root)  # index not in root
    with pytest.raises(FileNotFoundError, match=r"nope\.npz.*data/README\.md"):
        load_scene_info(tmp_path / "nope.npz")
    (megadepth_root / "Undistorted_SfM/0001/images/b.jpg").unlink()
    with pytest.raises(FileNotFoundError, match=r"b\.jpg.*data/README\.md"):
        MegaDepth1500(megadepth_root, index=megadepth_root / "index")[0]


def test_matched_pairs_pass_the_padding_masks(megadepth_root: Path) -> None:
    from twoview.models.matchers import SIFTMatcher

    ds = MatchedPairs(MegaDepth1500(megadepth_root, index=megadepth_root / "index"),
                      SIFTMatcher(max_keypoints=256), max_matches=256)
    item = ds[0]
    valid = item["x0"][item["mask"]]
    assert item["x0"].shape == (256, 2) and "mask0" not in item
    assert bool((valid[:, 1] < 624).all())  # no keypoint in the padding of image 0


@pytest.mark.skipif(not INDEX.is_dir(), reason=f"shared MegaDepth-1500 index absent: {INDEX}")
def test_real_index_files(tmp_path: Path) -> None:
    ds = MegaDepth1500(tmp_path, index=INDEX)  # images absent: only the index is read
    assert len(ds) == 1500 and len(ds.scenes) == 5
    assert [name for name, _ in ds.scenes][0] == "0022_0.1_0.3"
    ids = {f"{ds.scenes[s][0]}/{i}-{j}" for s, i, j, _ in ds.pairs}
    assert len(ids) == 1500
    for s, i, j, overlap in ds.pairs[::100]:
        info = ds.scenes[s][1]
        assert 0.0 <= overlap <= 1.0
        assert np.asarray(info["poses"][i]).shape == (4, 4)
        assert np.asarray(info["intrinsics"][j]).shape == (3, 3)
        assert str(info["image_paths"][i]).startswith("Undistorted_SfM/")
    with pytest.raises(FileNotFoundError, match=r"Undistorted_SfM.*data/README\.md"):
        ds[0]
