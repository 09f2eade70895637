"""Write tiny MegaDepth and ScanNet datasets in LoFTR's on-disk formats, for a dress rehearsal.

The pictures are rendered textured rooms (``twoview.data.RenderedTwoView``): the geometry is
consistent, the depth is exact and the poses are the ones the images were rendered with.
Every file the loaders read is written in the format of the real dataset (data/README.md):

* MegaDepth: scene-info pickles (``.npz`` suffix, LoFTR's keys, ``None`` for unused
  images), ``.h5`` depths (dataset ``depth``), ``.jpg`` colour images in
  ``Undistorted_SfM/``, list files; the training root, its index (``scene_info_0.1_0.7/``,
  ``scene_info_val_1500/``, ``trainvaltest_list/``) and the MegaDepth-1500 test root and index.
* ScanNet: per-scene ``color/*.jpg`` (larger than the depth, as in the real export),
  16-bit millimetre ``depth/*.png``, camera-to-world ``pose/*.txt``, pair indices
  ``name`` (P, 4) [+ ``score``] per training scene, ``intrinsics.npz`` valid at 640x480,
  and the ScanNet-1500 test root (``scannet_test_1500/``) with ``test.npz`` (``name``
  uint16, ``rel_pose`` float32).
* LoFTR checkpoints in the official format, ``{'state_dict': {'matcher.<key>': tensor}}``,
  with random weights: ``loftr/outdoor_ds.ckpt`` and ``loftr/indoor_ds.ckpt``.

Usage:
    python scripts/make_rehearsal_data.py OUT [--pairs-train 4 --pairs-val 3 --pairs-test 5]

The layout under OUT and the overrides that point each experiment at it are printed at the
end (and written to ``OUT/layout.json``).
"""

from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import torch
from kornia.feature import LoFTR

from twoview.data.rendered import RenderedTwoView, render_view
from twoview.data.scannet import INTRINSICS_SIZE, scene_key

RENDER_HW = (120, 160)
"""(H, W) at which the views are rendered (the depth resolution)."""
SCANNET_COLOR_SCALE = 2
"""ScanNet colour images are written this many times larger than the depth (as 1296x968 vs
640x480 in the real export), so the loader's resizing is exercised."""
MEGADEPTH_SCENES = {"train": ("0000", "0001"), "val": ("0002",), "test": ("0015", "0022")}
OVERLAP_BINS = ("0.1_0.3", "0.3_0.5")
SPLIT_SEEDS = {"train": 0, "val": 1, "test": 2}


def _views(split: str, n: int, same_k: bool) -> list[dict[str, Any]]:
    """``n`` rendered pairs: images (H, W) uint8, depths (H, W) float32, K, world-to-camera T."""
    ds = RenderedTwoView(split, seed=SPLIT_SEEDS[split],
                         num_pairs=n, image_size=RENDER_HW)
    pairs = []
    for i in range(n):
        scene, K0, K1, T0, T1 = ds.scene(i)
        if same_k:  # ScanNet: one K per scene
            K1 = K0
        views = []
        for K, T in ((K0, T0), (K1, T1)):
            image, depth, _ = render_view(scene, K, T, RENDER_HW)
            views.append({"image": np.round(image * 255).astype(np.uint8), "depth": depth,
                          "K": np.asarray(K, np.float64), "T": np.asarray(T, np.float64)})
        pairs.append({"views": views})
    return pairs


def _write_jpg(path: Path, gray: np.ndarray, scale: int = 1) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if scale != 1:
        gray = cv2.resize(gray, (gray.shape[1] * scale, gray.shape[0] * scale))
    color = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)  # the real datasets hold colour jpgs
    if not cv2.imwrite(str(path), color, [cv2.IMWRITE_JPEG_QUALITY, 95]):
        raise OSError(f"could not write {path}")


def _overlap(i: int) -> tuple[str, float]:
    b = OVERLAP_BINS[i % len(OVERLAP_BINS)]
    lo, hi = (float(v) for v in b.split("_"))
    return b, (lo + hi) / 2


def _megadepth_split(root: Path, index_dir: Path, split: str, n: int) -> list[str]:
    """Images, depths and scene infos of one split; returns the scene-info names."""
    scenes = MEGADEPTH_SCENES[split]
    infos: dict[str, dict[str, Any]] = {}
    for p, pair in enumerate(_views(split, n, same_k=False)):
        scene = scenes[p % len(scenes)]
        bin_name, overlap = _overlap(p)
        name = f"{scene}_{bin_name}"
        info = infos.setdefault(name, {k: [] for k in ("image_paths", "depth_paths",
                                                      "intrinsics", "poses")} | {"pair_infos": []})
        # an unused image entry first, as LoFTR's scene infos hold many None entries
        for key in ("image_paths", "depth_paths", "intrinsics", "poses"):
            info[key].append(None)
        ids = []
        for v, view in enumerate(pair["views"]):
            stem = f"{split}{p:03d}_{v}_{scene}"
            image_rel = f"Undistorted_SfM/{scene}/images/{stem}.jpg"
            depth_rel = f"phoenix/S6/zl548/MegaDepth_v1/{scene}/dense0/depths/{stem}.h5"
            _write_jpg(root / image_rel, view["image"])
            depth_path = root / depth_rel
            depth_path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(depth_path, "w") as f:
                f.create_dataset("depth", data=view["depth"].astype(np.float32))
            ids.append(len(info["image_paths"]))
            info["image_paths"].append(image_rel)
            info["depth_paths"].append(depth_rel)
            info["intrinsics"].append(view["K"])
            info["poses"].append(view["T"])
        h, w = RENDER_HW
        central = np.array([w / 2, h / 2, w / 2, h / 2], dtype=np.float64)
        info["pair_infos"].append((np.array(ids), np.float64(overlap), central))
    index_dir.mkdir(parents=True, exist_ok=True)
    for name, info in infos.items():
        out: dict[str, Any] = {"pair_infos": info["pair_infos"]}
        for key in ("image_paths", "depth_paths", "intrinsics", "poses"):
            out[key] = np.empty(len(info[key]), dtype=object)  # 1-D, entries str/array/None
            out[key][:] = info[key]
        with open(index_dir / f"{name}.npz", "wb") as f:  # a pickled dict, as LoFTR's
            pickle.dump(out, f, protocol=4)
    return sorted(infos)


def make_megadepth(out: Path, n_train: int, n_val: int, n_test: int) -> dict[str, str]:
    """MegaDepth training root + index and the MegaDepth-1500 test root + index."""
    train_root, index = out / "megadepth" / "train", out / "megadepth" / "index"
    lists = index / "trainvaltest_list"
    lists.mkdir(parents=True, exist_ok=True)
    names = _megadepth_split(train_root, index / "scene_info_0.1_0.7", "train", n_train)
    (lists / "train_list.txt").write_text("\n".join(names) + "\n")
    names = _megadepth_split(train_root, index / "scene_info_val_1500", "val", n_val)
    (lists / "val_list.txt").write_text("\n".join(names) + "\n")
    test_root = out / "megadepth" / "test"
    test_index = out / "index" / "megadepth_test_1500_scene_info"
    names = _megadepth_split(test_root, test_index, "test", n_test)
    # LoFTR's file has no trailing newline
    (test_index / "megadepth_test_1500.txt").write_text("\n".join(names))
    return {"train_root": str(train_root), "train_index": str(index),
            "test_root": str(test_root), "test_index": str(test_index)}


def _scannet_k(K: np.ndarray) -> np.ndarray:
    """K of a RENDER_HW view rescaled to the 640x480 at which intrinsics.npz is valid."""
    sx, sy = INTRINSICS_SIZE[1] / RENDER_HW[1], INTRINSICS_SIZE[0] / RENDER_HW[0]
    return np.diag([sx, sy, 1.0]) @ K


def make_scannet(out: Path, n_train: int, n_val: int, n_test: int) -> dict[str, str]:
    """ScanNet training root + index (train and val scenes) and the ScanNet-1500 test root."""
    train_root, index = out / "scannet" / "train", out / "scannet" / "index"
    intrinsics: dict[str, np.ndarray] = {}
    first_scene = {"train": 0, "val": 500}
    for split, n in (("train", n_train), ("val", n_val)):
        names = []
        for p, pair in enumerate(_views(split, n, same_k=True)):
            scene, sub = first_scene[split] + p, 0
            key = scene_key(scene, sub)
            frames = (15 * p, 15 * p + 30)
            folder = train_root / key
            for frame, view in zip(frames, pair["views"], strict=True):
                _write_jpg(folder / "color" / f"{frame}.jpg", view["image"], SCANNET_COLOR_SCALE)
                mm = np.round(view["depth"] * 1000.0)
                if mm.max() >= 2**16:
                    raise ValueError(f"{key}: depth beyond the 16-bit millimetre range")
                (folder / "depth").mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(folder / "depth" / f"{frame}.png"), mm.astype(np.uint16))
                (folder / "pose").mkdir(parents=True, exist_ok=True)
                np.savetxt(folder / "pose" / f"{frame}.txt", np.linalg.inv(view["T"]), fmt="%.9f")
            intrinsics[key] = _scannet_k(pair["views"][0]["K"])
            scene_dir = index / "scene_data" / split
            scene_dir.mkdir(parents=True, exist_ok=True)
            np.savez(scene_dir / f"{key}.npz", name=np.array([[scene, sub, *frames]]),
                     score=np.array([_overlap(p)[1]]))
            names.append(key)
        list_name = {"train": "train_list/scannet_all.txt", "val": "val_list/scannet_val.txt"}
        list_path = index / "scene_data" / list_name[split]
        list_path.parent.mkdir(parents=True, exist_ok=True)
        list_path.write_text("\n".join(f"{n}.npz" for n in names) + "\n")
    np.savez(index / "intrinsics.npz", **intrinsics)

    test_root = out / "scannet" / "test"
    test_index = out / "index" / "scannet_test_1500"
    test_index.mkdir(parents=True, exist_ok=True)
    rows, rel, test_k = [], [], {}
    for p, pair in enumerate(_views("test", n_test, same_k=True)):
        scene, sub = 707 + p // 2, p % 2  # two pairs share a scene where they can
        key = scene_key(scene, sub)
        frames = (30 * p, 30 * p + 45)
        for frame, view in zip(frames, pair["views"], strict=True):
            _write_jpg(test_root / "scannet_test_1500" / key / "color" / f"{frame}.jpg",
                       view["image"], SCANNET_COLOR_SCALE)
        v0, v1 = pair["views"]
        T = v1["T"] @ np.linalg.inv(v0["T"])
        rows.append([scene, sub, *frames])
        rel.append(T[:3].reshape(12))
        test_k[key] = _scannet_k(v0["K"])
    np.savez(test_index / "test.npz", name=np.array(rows, dtype=np.uint16),
             rel_pose=np.array(rel, dtype=np.float32))
    np.savez(test_index / "intrinsics.npz", **test_k)
    (test_index / "scannet_test.txt").write_text("test.npz\n")
    return {"train_root": str(train_root), "train_index": str(index),
            "test_root": str(test_root), "test_index": str(test_index)}


def make_loftr_checkpoints(out: Path, seed: int = 0) -> dict[str, str]:
    """Random-weight LoFTR checkpoints in the official layout (``matcher.`` prefix)."""
    folder = out / "loftr"
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for offset, name in enumerate(("outdoor_ds.ckpt", "indoor_ds.ckpt")):
        torch.manual_seed(seed + offset)
        model = LoFTR(pretrained=None)
        sd = {f"matcher.{k}": v.clone() for k, v in model.state_dict().items()}
        torch.save({"state_dict": sd}, folder / name)
        paths[name.split("_")[0]] = str(folder / name)
    return paths


def make_all(out: Path, n_train: int = 4, n_val: int = 3, n_test: int = 5) -> dict[str, Any]:
    """Every dataset and checkpoint under ``out``; returns (and writes) the layout."""
    out.mkdir(parents=True, exist_ok=True)
    layout = {"megadepth": make_megadepth(out, n_train, n_val, n_test),
              "scannet": make_scannet(out, n_train, n_val, n_test),
              "loftr": make_loftr_checkpoints(out),
              "pairs": {"train": n_train, "val": n_val, "test": n_test},
              "render_hw": list(RENDER_HW)}
    (out / "layout.json").write_text(json.dumps(layout, indent=2) + "\n")
    return layout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--pairs-train", type=int, default=4)
    parser.add_argument("--pairs-val", type=int, default=3)
    parser.add_argument("--pairs-test", type=int, default=5)
    args = parser.parse_args()
    layout = make_all(args.out, args.pairs_train, args.pairs_val, args.pairs_test)
    print(json.dumps(layout, indent=2))


if __name__ == "__main__":
    main()
