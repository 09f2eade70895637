"""ScanNet loaders on tiny fixtures in LoFTR's exact formats, and on the shared 7-pair sample."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from twoview.data import MatchedPairs, ScanNet1500, ScanNetDataset
from twoview.data.scannet import read_scannet_depth, read_scannet_pose

SAMPLE = Path(__file__).resolve().parents[2].parent / "shared/data/scannet1500_sample"
NAMES = np.array([[1, 0, 0, 10], [2, 1, 5, 7]], dtype=np.uint16)
IMG_HW = (120, 160)  # stored jpg size (H, W); the loader resizes to 480x640


def _rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.deg2rad(deg))
    return R


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (IMG_HW[0] // 8, IMG_HW[1] // 8), dtype=np.uint8)
    return cv2.resize(small, IMG_HW[::-1], interpolation=cv2.INTER_CUBIC)


def _c2w(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = _rotation(rng.normal(size=3), rng.uniform(5, 40))
    T[:3, 3] = rng.normal(size=3)
    return T


@pytest.fixture
def scannet_root(tmp_path: Path) -> Path:
    """A ScanNet-1500 root with 2 pairs (test.npz, intrinsics.npz, jpgs) plus training files."""
    rel = np.zeros((2, 12), np.float32)
    for p, (scene, sub, f0, f1) in enumerate(NAMES):
        folder = tmp_path / "scannet_test_1500" / f"scene{scene:04d}_{sub:02d}"
        for kind in ("color", "depth", "pose"):
            (folder / kind).mkdir(parents=True, exist_ok=True)
        for f in (f0, f1):
            cv2.imwrite(str(folder / "color" / f"{f}.jpg"), _texture(int(f)))
            depth_mm = np.full(IMG_HW, 1000 + 10 * int(f), np.uint16)
            depth_mm[:10] = 0
            cv2.imwrite(str(folder / "depth" / f"{f}.png"), depth_mm)
            np.savetxt(folder / "pose" / f"{f}.txt", _c2w(int(f)))
        T = np.linalg.inv(_c2w(int(f1))) @ _c2w(int(f0))
        rel[p] = T[:3].reshape(-1)
    np.savez(tmp_path / "test.npz", name=NAMES, rel_pose=rel)
    K = {f"scene{s:04d}_{u:02d}": np.array([[577.0 + s, 0, 319.5], [0, 578.0, 239.5], [0, 0, 1]])
         for s, u, _, _ in NAMES}
    np.savez(tmp_path / "intrinsics.npz", **K)
    return tmp_path


def test_scannet1500_items(scannet_root: Path) -> None:
    ds = ScanNet1500(scannet_root)
    assert len(ds) == 2 and ds.name == "scannet1500"
    item = ds[1]
    assert item["pair_id"] == "scene0002_01_5_7"
    assert item["image0"].shape == (1, 480, 640) and item["image0"].dtype == torch.float32
    assert 0.0 <= float(item["image0"].min()) and float(item["image0"].max()) <= 1.0
    jpg = cv2.imread(str(scannet_root / "scannet_test_1500/scene0002_01/color/5.jpg"), 0)
    want = torch.from_numpy(cv2.resize(jpg, (640, 480)).astype(np.float32) / 255)
    torch.testing.assert_close(item["image0"][0], want)
    torch.testing.assert_close(item["scale0"], torch.tensor([160 / 640, 120 / 480]))
    K = np.load(scannet_root / "intrinsics.npz")["scene0002_01"]
    torch.testing.assert_close(item["K0"], torch.as_tensor(K, dtype=torch.float32))
    torch.testing.assert_close(item["K1"], item["K0"])
    T = np.eye(4)
    T[:3] = np.load(scannet_root / "test.npz")["rel_pose"][1].reshape(3, 4)
    torch.testing.assert_close(item["T_0to1"], torch.as_tensor(T, dtype=torch.float32))
    torch.testing.assert_close(item["T_1to0"] @ item["T_0to1"], torch.eye(4), atol=1e-5,
                               rtol=0)
    assert "depth0" not in item
    assert item["image_size"].tolist() == [480, 640]


def test_other_image_size_rescales_K(scannet_root: Path) -> None:
    item = ScanNet1500(scannet_root, image_size=(240, 320))[0]
    K = np.load(scannet_root / "intrinsics.npz")["scene0001_00"]
    want = np.diag([0.5, 0.5, 1.0]) @ K
    assert item["image1"].shape == (1, 240, 320)
    torch.testing.assert_close(item["K1"], torch.as_tensor(want, dtype=torch.float32))
    torch.testing.assert_close(item["scale1"], torch.tensor([0.5, 0.5]))


def test_separate_index_folder(
    scannet_root: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    index = tmp_path_factory.mktemp("index")
    for f in ("test.npz", "intrinsics.npz"):
        (index / f).write_bytes((scannet_root / f).read_bytes())
        (scannet_root / f).unlink()
    assert ScanNet1500(scannet_root, index=index)[0]["pair_id"] == "scene0001_00_0_10"
    with pytest.raises(FileNotFoundError, match="test.npz"):
        ScanNet1500(scannet_root)


def test_training_mode_reads_depth_and_c2w_poses(scannet_root: Path) -> None:
    intr = scannet_root / "intrinsics.npz"
    index = scannet_root / "scene_data"
    index.mkdir()
    for p, (s, u, _, _) in enumerate(NAMES):
        np.savez(index / f"scene{s:04d}_{u:02d}.npz", name=NAMES[p:p + 1],
                 score=np.array([0.2 + 0.5 * p]))
    (scannet_root / "list.txt").write_text("scene0001_00\nscene0002_01.npz\n")
    ds = ScanNetDataset.from_list(scannet_root, index, scannet_root / "list.txt", intr,
                                  image_dir="scannet_test_1500")
    assert len(ds) == 2 and ds.mode == "train"
    item = ds[0]
    assert item["depth0"].shape == (480, 640)
    assert float(item["depth0"][200, 300]) == pytest.approx(1.0)  # frame 0: 1000 mm
    assert float(item["depth1"][200, 300]) == pytest.approx(1.1)  # frame 10: 1100 mm
    assert float(item["depth0"][:20].abs().max()) == 0.0  # unknown depth stays 0
    T0, T1 = _c2w(0), _c2w(10)
    X_world = np.array([0.3, -0.2, 2.5, 1.0])
    X0 = np.linalg.inv(T0) @ X_world
    np.testing.assert_allclose(item["T_0to1"].double().numpy() @ X0,
                               np.linalg.inv(T1) @ X_world, atol=1e-5)
    np.testing.assert_allclose(read_scannet_pose(
        scannet_root / "scannet_test_1500/scene0001_00/pose/10.txt"), T1)
    depth = read_scannet_depth(scannet_root / "scannet_test_1500/scene0001_00/depth/0.png")
    assert depth.dtype == np.float32 and depth.shape == IMG_HW
    kept = ScanNetDataset.from_list(scannet_root, index, scannet_root / "list.txt", intr,
                                    image_dir="scannet_test_1500", min_overlap_score=0.5)
    assert len(kept) == 1 and kept[0]["pair_id"] == "scene0002_01_5_7"


def test_missing_data_is_one_clear_error(scannet_root: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"data\.root.*data/README\.md"):
        ScanNet1500(None)
    missing = tmp_path / "nowhere"
    with pytest.raises(FileNotFoundError, match=rf"{missing}.*data/README\.md"):
        ScanNet1500(missing)
    (scannet_root / "scannet_test_1500/scene0001_00/color/10.jpg").unlink()
    with pytest.raises(FileNotFoundError, match=r"10\.jpg.*data/README\.md"):
        ScanNet1500(scannet_root)[0]


@pytest.mark.skipif(not SAMPLE.is_dir(), reason=f"shared ScanNet-1500 sample absent: {SAMPLE}")
def test_shared_sample() -> None:
    ds = ScanNet1500(SAMPLE)
    assert len(ds) == 7
    item = ds[0]
    assert item["pair_id"] == "scene0711_00_1680_1995"
    assert item["image0"].shape == (1, 480, 640)
    torch.testing.assert_close(item["scale0"], torch.tensor([1296 / 640, 968 / 480]))
    K = np.load(SAMPLE / "intrinsics.npz")["scene0711_00"]
    torch.testing.assert_close(item["K0"], torch.as_tensor(K, dtype=torch.float32))
    R = item["T_0to1"][:3, :3].double()
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-4, rtol=0)
    ids = [ds[i]["pair_id"] for i in range(len(ds))]
    assert len(set(ids)) == 7 and all(i.startswith("scene07") for i in ids)


def test_matched_pairs_item_contract(scannet_root: Path) -> None:
    calls = []

    class FakeMatcher:
        """Returns 3 fixed matches as a Matches-like object."""

        def __call__(self, image0, image1, mask0=None, mask1=None):
            from twoview.models.matchers import Matches

            calls.append((tuple(image0.shape), mask0))
            k = torch.tensor([[1.0, 1.0], [100.0, 200.0], [639.0, 10.0]])
            tau = torch.tensor([[0.5, 0, 0, 1], [0.9, 0, 0, 1], [0.7, 0, 0, 1]])
            return Matches(k, k + 1, torch.zeros(3, dtype=torch.int64), tau)

    ds = MatchedPairs(ScanNet1500(scannet_root), FakeMatcher(), max_matches=8, cache=True)
    item = ds[0]
    assert calls == [((1, 480, 640), None)]
    assert item["x0"].shape == (8, 2) and item["tau"].shape == (8, 4)
    assert item["mask"].sum() == 3 and item["num_matches"] == 3
    assert "image0" not in item and item["pair_id"] == "scene0001_00_0_10"
    ds[0]
    assert len(calls) == 1  # cached
    border = MatchedPairs(ScanNet1500(scannet_root), FakeMatcher(), max_matches=8,
                          border_px=4)[0]
    assert border["num_matches"] == 1
    torch.testing.assert_close(border["x0"][0], torch.tensor([100.0, 200.0]))
