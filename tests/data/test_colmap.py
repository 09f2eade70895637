"""twoview.data.colmap and scripts/pairs_from_colmap.py on tiny COLMAP models written here
(text and binary) from the cameras of RenderedTwoView."""

from __future__ import annotations

import importlib.util
import itertools
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from twoview.data import CalibratedPairs, RenderedTwoView
from twoview.data.colmap import CAMERA_MODELS, read_model, select_pairs
from twoview.data.pairs_file import read_pairs_file

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "pairs_from_colmap.py"
MODEL_IDS = {name: i for i, (name, _) in CAMERA_MODELS.items()}
# one camera per image, in these models (all distortion-free), to cover each pinhole layout
MODELS = ["PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV"]
SIZE = (240, 320)  # (H, W) of RenderedTwoView's cameras


def _scene() -> dict:
    """6 images (poses and K of 3 RenderedTwoView pairs) and random tracks of 60 points."""
    ds = RenderedTwoView("test", num_pairs=3, image_size=SIZE)
    Ks, poses = [], []
    for i in range(3):
        _, K0, K1, T0, T1 = ds.scene(i)
        Ks += [K0, K1]
        poses += [T0, T1]
    Ks[0] = Ks[0].copy()
    Ks[0][1, 1] *= 1.01  # the PINHOLE camera: fx != fy
    rng = np.random.default_rng(0)
    tracks = {}
    for p in range(60):
        seen = np.flatnonzero(rng.random(6) < 0.45)
        if seen.size >= 1:
            tracks[1000 + 7 * p] = seen + 1  # image ids 1..6, point ids not contiguous
    return {"K": Ks, "T": poses, "tracks": tracks,
            "names": [f"seq{k // 3}/{k:03d}.png" for k in range(6)]}


def _params(model: str, K: np.ndarray, distortion: float = 0.0) -> list[float]:
    """COLMAP parameters of K (pixel centres at 0.5 in COLMAP)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    extra = {"SIMPLE_PINHOLE": 0, "SIMPLE_RADIAL": 1, "RADIAL": 2, "PINHOLE": 0, "OPENCV": 4,
             "FULL_OPENCV": 8, "OPENCV_FISHEYE": 4}[model]
    head = [fx, cx, cy] if model.startswith(("SIMPLE", "RADIAL")) else [fx, fy, cx, cy]
    return head + [distortion] + [0.0] * (extra - 1) if extra else head


def _num(v: float | int) -> str:
    return str(v) if isinstance(v, int) else repr(float(v))  # repr: exact float round trip


def _qvec(T: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return [w, x, y, z]


def write_model(folder: Path, scene: dict, binary: bool, models: list[str] = MODELS,
                distortion: dict[int, float] | None = None) -> Path:
    """A COLMAP model (COLMAP's documented text or binary format) of ``scene``."""
    folder.mkdir(parents=True, exist_ok=True)
    distortion = distortion or {}
    cams = [(k + 1, models[k], _params(models[k], scene["K"][k], distortion.get(k + 1, 0.0)))
            for k in range(6)]
    obs = {k + 1: [p for p, seen in scene["tracks"].items() if k + 1 in seen] for k in range(6)}
    images = [(k + 1, _qvec(scene["T"][k]), scene["T"][k][:3, 3].tolist(), k + 1,
               scene["names"][k], obs[k + 1]) for k in range(6)]
    h, w = SIZE
    if not binary:
        (folder / "cameras.txt").write_text("# Camera list\n" + "".join(
            f"{i} {m} {w} {h} {' '.join(map(_num, p))}\n" for i, m, p in cams))
        lines = ["# Image list with two lines of data per image:"]
        for i, q, t, c, name, pts in images:
            lines.append(" ".join(map(_num, [i, *q, *t, c])) + f" {name}")
            lines.append(" ".join(f"{5.0 + j} {6.0 + j} {p}" for j, p in enumerate(pts)))
        (folder / "images.txt").write_text("\n".join(lines) + "\n")
        (folder / "points3D.txt").write_text("".join(
            f"{p} 0.1 0.2 3.0 10 20 30 0.5 "
            + " ".join(f"{i} {obs[i].index(p)}" for i in seen) + "\n"
            for p, seen in scene["tracks"].items()))
        return folder
    blob = struct.pack("<Q", len(cams))
    for i, m, p in cams:
        blob += struct.pack(f"<iiQQ{len(p)}d", i, MODEL_IDS[m], w, h, *p)
    (folder / "cameras.bin").write_bytes(blob)
    blob = struct.pack("<Q", len(images))
    for i, q, t, c, name, pts in images:
        blob += struct.pack("<I7di", i, *q, *t, c) + name.encode() + b"\0"
        blob += struct.pack("<Q", len(pts))
        blob += b"".join(struct.pack("<ddq", 5.0 + j, 6.0, p) for j, p in enumerate(pts))
    (folder / "images.bin").write_bytes(blob)
    blob = struct.pack("<Q", len(scene["tracks"]))
    for p, seen in scene["tracks"].items():
        blob += struct.pack("<Q3d3BdQ", p, 0.1, 0.2, 3.0, 10, 20, 30, 0.5, len(seen))
        blob += b"".join(struct.pack("<II", i, obs[i].index(p)) for i in seen)
    (folder / "points3D.bin").write_bytes(blob)
    return folder


def _expected_covisible(scene: dict) -> dict[tuple[int, int], int]:
    count = {}
    for a, b in itertools.combinations(range(6), 2):
        count[a, b] = sum((a + 1 in s) and (b + 1 in s) for s in scene["tracks"].values())
    return count


@pytest.fixture(scope="module")
def scene() -> dict:
    return _scene()


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_round_trip_pairs_K_and_T(tmp_path: Path, scene: dict, binary: bool) -> None:
    model = read_model(write_model(tmp_path / "sparse", scene, binary))
    assert [model.cameras[k + 1].model for k in range(6)] == MODELS
    pairs = select_pairs(model, min_covisible=1)
    expected = {ab: c for ab, c in _expected_covisible(scene).items() if c >= 1}
    got = {}
    for m in range(len(pairs["im0"])):
        a, b = scene["names"].index(pairs["im0"][m]), scene["names"].index(pairs["im1"][m])
        assert a < b  # names sort like the indices here
        got[a, b] = int(pairs["covisible"][m])
        np.testing.assert_allclose(pairs["K0"][m], scene["K"][a], rtol=0, atol=1e-9)
        np.testing.assert_allclose(pairs["K1"][m], scene["K"][b], rtol=0, atol=1e-9)
        T = scene["T"][b] @ np.linalg.inv(scene["T"][a])
        np.testing.assert_allclose(pairs["T_0to1"][m], T, rtol=0, atol=1e-9)
    assert got == expected
    assert list(zip(pairs["im0"], pairs["im1"])) == sorted(zip(pairs["im0"], pairs["im1"]))


def test_text_and_binary_agree_and_binary_wins(tmp_path: Path, scene: dict) -> None:
    text = select_pairs(read_model(write_model(tmp_path / "m", scene, binary=False)), 1)
    write_model(tmp_path / "m", scene, binary=True, models=["PINHOLE"] * 6)
    both = read_model(tmp_path / "m")  # .bin and .txt: the .bin files, as COLMAP reads them
    assert {c.model for c in both.cameras.values()} == {"PINHOLE"}
    binary = select_pairs(both, 1)
    for key, value in text.items():
        if value.dtype.kind == "f":
            np.testing.assert_allclose(binary[key], value, rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(binary[key], value)


def test_covisibility_rotation_and_subsample_filters(tmp_path: Path, scene: dict) -> None:
    model = read_model(write_model(tmp_path / "m", scene, binary=True))
    counts = _expected_covisible(scene)
    threshold = sorted(counts.values())[len(counts) // 2]
    pairs = select_pairs(model, min_covisible=threshold)
    assert len(pairs["im0"]) == sum(c >= threshold for c in counts.values())
    assert (pairs["covisible"] >= threshold).all()
    full = select_pairs(model, min_covisible=1)
    lo, hi = np.percentile(full["rot_deg"], [25, 75])
    ranged = select_pairs(model, min_covisible=1, min_rot_deg=lo, max_rot_deg=hi)
    assert 0 < len(ranged["im0"]) < len(full["im0"])
    assert ((ranged["rot_deg"] >= lo) & (ranged["rot_deg"] <= hi)).all()
    sub = select_pairs(model, min_covisible=1, max_pairs=3, seed=5)
    again = select_pairs(model, min_covisible=1, max_pairs=3, seed=5)
    np.testing.assert_array_equal(sub["im0"], again["im0"])
    np.testing.assert_array_equal(sub["im1"], again["im1"])
    assert set(zip(sub["im1"], sub["im0"])) <= set(zip(full["im1"], full["im0"]))
    with pytest.raises(ValueError, match="no image pair has >= 1000 covisible"):
        select_pairs(model, min_covisible=1000)


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_distortion_is_refused_naming_camera_and_model(tmp_path: Path, scene: dict,
                                                       binary: bool) -> None:
    folder = write_model(tmp_path / "m", scene, binary, distortion={3: -0.02})
    with pytest.raises(ValueError, match="camera 3: model SIMPLE_RADIAL has non-zero "
                                         r"distortion \[-0.02\]") as err:
        select_pairs(read_model(folder), min_covisible=1)
    assert "\n" not in str(err.value)
    fisheye = write_model(tmp_path / "f", scene, binary, models=["OPENCV_FISHEYE"] * 6)
    with pytest.raises(ValueError, match="camera 1: model OPENCV_FISHEYE is not a pinhole"):
        select_pairs(read_model(fisheye), min_covisible=1)


def test_bad_model_files_are_one_line_errors(tmp_path: Path, scene: dict) -> None:
    folder = write_model(tmp_path / "m", scene, binary=True)
    (folder / "points3D.bin").write_bytes((folder / "points3D.bin").read_bytes()[:-5])
    with pytest.raises(ValueError, match="points3D.bin: truncated"):
        read_model(folder)
    (folder / "points3D.bin").unlink()
    with pytest.raises(FileNotFoundError, match="no points3D.bin or points3D.txt"):
        read_model(folder)


def _load_script():
    spec = importlib.util.spec_from_file_location("pairs_from_colmap", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _images(root: Path, scene: dict) -> Path:
    for name in scene["names"]:
        (root / "images" / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "images" / name), np.zeros(SIZE, dtype=np.uint8))
    return root / "images"


def test_script_writes_pairs_the_dataset_reads(tmp_path: Path, scene: dict) -> None:
    model = write_model(tmp_path / "sparse", scene, binary=False)
    images = _images(tmp_path / "data", scene)
    res = subprocess.run([sys.executable, str(SCRIPT), str(model), "--images", str(images),
                          "--min-covisible", "2", "--scene", "rooms"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert f"data.root={tmp_path / 'data'}" in res.stdout
    pairs = read_pairs_file(tmp_path / "data" / "pairs.npz")
    expected = select_pairs(read_model(model), min_covisible=2)
    np.testing.assert_array_equal(pairs["im0"], expected["im0"])
    np.testing.assert_allclose(pairs["T_0to1"], expected["T_0to1"], rtol=0, atol=1e-12)
    ds = CalibratedPairs(tmp_path / "data", scenes=["rooms"])
    assert len(ds) == len(expected["im0"]) and ds[0]["scene"] == "rooms"


def test_script_errors_are_one_line(tmp_path: Path, scene: dict,
                                    capsys: pytest.CaptureFixture) -> None:
    script = _load_script()
    images = _images(tmp_path / "data", scene)
    model = write_model(tmp_path / "sparse", scene, binary=True, distortion={5: 0.1})
    with pytest.raises(SystemExit, match="^pairs_from_colmap.py: camera 5: model OPENCV has"):
        script.main([str(model), "--images", str(images), "--min-covisible", "1"])
    (images / scene["names"][0]).unlink()
    clean = write_model(tmp_path / "clean", scene, binary=True)
    with pytest.raises(SystemExit, match=f"image {scene['names'][0]} of the model is not in"):
        script.main([str(clean), "--images", str(images), "--min-covisible", "1"])
    with pytest.raises(SystemExit):
        script.main(["--help"])
    assert "distortion" in capsys.readouterr().out
