"""data.rendered_hard: each hardness knob of the hard rendered rooms changes what it says, a
neutral hardness renders the plain pairs exactly, and tiny caches of the preset build."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from twoview.data import Hardness, RenderedTwoView
from twoview.data.match_cache import MatchCacheDataset
from twoview.data.match_cache_build import build_match_cache
from twoview.data.rendered_hard import add_box_copies, add_occluders, degrade, harden_faces
from twoview.data.rendered_scene import ROOM_PLANES, Scene, face_texture, make_scene, render_view
from twoview.errors import UsageError

CONF = Path(__file__).resolve().parents[2] / "conf"
SIZE = (60, 80)
ORBIT = (5.0, 40.0)


def _pair(hardness: dict | None, index: int = 0, split: str = "test") -> dict:
    ds = RenderedTwoView(split, seed=0, num_pairs=index + 1, image_size=SIZE,
                         rotation_deg=ORBIT, hardness=hardness)
    return ds[index]


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_neutral_hardness_renders_the_plain_pairs_exactly() -> None:
    for index in range(3):
        plain, neutral = _pair(None, index), _pair({}, index)
        for key in ("image0", "image1", "depth0", "depth1", "T_0to1", "K0", "K1"):
            assert torch.equal(plain[key], neutral[key]), (index, key)


@pytest.mark.parametrize("bad, match", [
    ({"gain": [1.2, 0.8]}, r"Hardness.gain: expected 0.001 <= min <= max, got \[1.2, 0.8\]"),
    ({"periodic_prob": 1.5}, "Hardness.periodic_prob: expected a probability"),
    ({"jpeg_quality": [0, 90]}, "Hardness.jpeg_quality"),
    ({"vignetting": [0.0, 2.0]}, r"Hardness.vignetting: expected 0.0 <= min <= max <= 1.0"),
    ({"blurr": [0, 1]}, "hardness: .*unexpected keyword argument 'blurr'"),
])
def test_bad_knobs_are_one_line_errors(bad: dict, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        RenderedTwoView("test", num_pairs=1, image_size=SIZE, rotation_deg=ORBIT, hardness=bad)


def test_distance_ratio_needs_the_orbit_cameras() -> None:
    with pytest.raises(UsageError, match="distance_ratio needs the orbit cameras"):
        RenderedTwoView("test", num_pairs=1, image_size=SIZE,
                        hardness={"distance_ratio": [1.5, 1.6]})


def test_periodic_faces_repeat_with_their_tile() -> None:
    # one face at z = 2 facing the camera: 1 m is f / z = 50 px, the 20-texel tile at
    # 10 texels per metre spans 2 m = 100 px along x
    scene = Scene(origin=np.array([[-4.0, -3.0, 2.0]]), axis_u=np.array([[1.0, 0, 0]]),
                  axis_v=np.array([[0, 1.0, 0]]), extent=np.array([[8.0, 6.0]]),
                  texture=np.array([4]), density=np.array([10.0]),
                  offset=np.array([[37.0, 11.0]]), gain=np.array([[1.0, 0.0]]),
                  period=np.array([20.0]))
    K = np.array([[100.0, 0, 150], [0, 100.0, 50], [0, 0, 1]])
    image, depth, mask = render_view(scene, K, np.eye(4), (100, 300))
    assert mask.all() and np.allclose(depth, 2.0)
    tile, border = face_texture(scene, 0)
    assert tile.shape == (20, 20) and border == cv2.BORDER_WRAP
    np.testing.assert_allclose(image[:, :200], image[:, 100:], atol=1e-5)
    plain = replace(scene, period=np.array([0.0]))
    untiled, _, _ = render_view(plain, K, np.eye(4), (100, 300))
    assert np.abs(untiled[:, :200] - untiled[:, 100:]).mean() > 0.05


def test_harden_faces_draws_tiles_and_low_texture_per_face() -> None:
    scene = make_scene(_rng())
    tiled = harden_faces(scene, Hardness(periodic_prob=1.0, period_texels=(12, 16)), _rng(1))
    assert ((tiled.period >= 12) & (tiled.period <= 16)).all()
    low = harden_faces(scene, Hardness(low_texture_prob=1.0, low_texture_contrast=(0.02, 0.05)),
                       _rng(1))
    assert low.period is None
    assert ((low.gain[:, 0] >= 0.02) & (low.gain[:, 0] <= 0.05)).all()
    # the face's mean level is kept
    np.testing.assert_allclose(low.gain[:, 0] / 2 + low.gain[:, 1],
                               scene.gain[:, 0] / 2 + scene.gain[:, 1])
    plain = _pair(None, 1)["image0"]
    flat = _pair({"low_texture_prob": 1.0}, 1)["image0"]
    grad = lambda im: float(np.abs(np.diff(im[0].numpy(), axis=1)).mean())  # noqa: E731
    assert grad(flat) < 0.3 * grad(plain)


def test_box_copies_are_identical_and_moved_along_the_floor() -> None:
    scene = make_scene(_rng(3))
    copied = add_box_copies(scene, Hardness(box_copies=(3, 3)), _rng(4))
    added = len(copied) - len(scene)
    assert added > 0 and added % 5 == 0
    box = slice(ROOM_PLANES, ROOM_PLANES + 5)
    for k in range(added // 5):
        new = slice(len(scene) + 5 * k, len(scene) + 5 * k + 5)
        for field in ("axis_u", "axis_v", "extent", "texture", "density", "offset", "gain"):
            np.testing.assert_array_equal(getattr(copied, field)[new], getattr(scene, field)[box])
        shift = copied.origin[new] - scene.origin[box]
        assert np.allclose(shift, shift[0]) and shift[0, 1] == 0 and np.abs(shift[0]).sum() > 0


def test_occluders_stand_in_front_of_a_camera() -> None:
    ds = RenderedTwoView("test", seed=0, num_pairs=1, image_size=SIZE, rotation_deg=ORBIT)
    scene, K0, K1, T0, T1 = ds.scene(0)
    hard = Hardness(occluders=(3, 3))
    occluded = add_occluders(scene, (T0, T1), (K0, K1), SIZE, hard, _rng(5), (0, 1))
    assert len(occluded) > len(scene)
    centres = [-T[:3, :3].T @ T[:3, 3] for T in (T0, T1)]
    for p in range(len(scene), len(occluded)):
        mid = occluded.origin[p] + 0.5 * (occluded.extent[p, 0] * occluded.axis_u[p]
                                          + occluded.extent[p, 1] * occluded.axis_v[p])
        assert min(np.linalg.norm(mid - c) for c in centres) >= 0.5 - 1e-9
    item = _pair({"occluders": [3, 3]})
    plain = _pair(None)
    near = lambda it: float((it["depth0"][it["mask0"]] < 1.6).float().mean()  # noqa: E731
                            + (it["depth1"][it["mask1"]] < 1.6).float().mean())
    assert near(item) > near(plain)


def test_moving_light_shades_the_views_differently() -> None:
    plain, lit = _pair(None, 2), _pair({"light_move": 2.0}, 2)
    for view in ("image0", "image1"):
        assert not torch.equal(plain[view], lit[view])
        ratio = lit[view][plain[view] > 0.1] / plain[view][plain[view] > 0.1]
        assert ratio.min() >= 0.35 - 1e-4 and ratio.max() <= 1.0 + 1e-4
    assert torch.equal(plain["depth0"], lit["depth0"])  # shading is photometric only


def test_distance_ratio_changes_the_scale() -> None:
    def depth_ratio(lo: float, hi: float) -> float:
        ds = RenderedTwoView("test", seed=0, num_pairs=6, image_size=SIZE, rotation_deg=ORBIT,
                             hardness={"distance_ratio": [lo, hi]})
        return float(np.median([float(ds[i]["depth1"][ds[i]["mask1"]].median()
                                       / ds[i]["depth0"][ds[i]["mask0"]].median())
                                 for i in range(6)]))
    # camera 1 backs off (or closes in): the scene it sees is farther (nearer) than view 0's
    assert depth_ratio(1.5, 1.6) > 1.03 > depth_ratio(0.95, 1.05) > 0.9 > depth_ratio(0.6, 0.65)


def _image() -> np.ndarray:
    return RenderedTwoView("test", seed=0, num_pairs=1, image_size=(120, 160),
                           rotation_deg=ORBIT)[0]["image0"][0].numpy()


def _sharpness(im: np.ndarray) -> float:
    return float(cv2.Laplacian(im, cv2.CV_32F).var())


@pytest.mark.parametrize("knob", ["gain", "gamma", "vignetting", "blur_sigma", "motion_blur_px",
                                  "noise_std", "jpeg_quality"])
def test_each_photometric_knob_does_what_it_says(knob: str) -> None:
    image = _image()
    assert degrade(image, Hardness(), _rng()) is not None
    np.testing.assert_array_equal(degrade(image, Hardness(), _rng()), image)
    settings = {"gain": (0.5, 0.5), "gamma": (2.0, 2.0), "vignetting": (0.8, 0.8),
                "blur_sigma": (2.0, 2.0), "motion_blur_px": (7.0, 7.0),
                "noise_std": (0.05, 0.05), "jpeg_quality": (10.0, 10.0)}
    out = degrade(image, Hardness(**{knob: settings[knob]}), _rng())
    assert out.shape == image.shape and out.dtype == np.float32
    assert out.min() >= 0.0 and out.max() <= 1.0
    if knob == "gain":
        np.testing.assert_allclose(out, 0.5 * image, atol=1e-6)
    elif knob == "gamma":
        np.testing.assert_allclose(out, image ** 2, atol=1e-6)
    elif knob == "vignetting":
        assert out[0, 0] <= 0.2 * image[0, 0] + 1e-6
        assert out[60, 80] == pytest.approx(image[60, 80], abs=1e-3)
    elif knob in ("blur_sigma", "motion_blur_px"):
        assert _sharpness(out) < 0.5 * _sharpness(image)
        assert out.mean() == pytest.approx(image.mean(), abs=0.01)
    elif knob == "noise_std":
        assert float((out - image).std()) == pytest.approx(0.05, rel=0.2)
    else:
        np.testing.assert_array_equal(out * 255, np.round(out * 255))
        assert 0 < np.abs(out - image).mean() < 0.1


def test_the_preset_composes_with_disjoint_test_textures() -> None:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["data=rendered_photo_hard"])
    splits = {name: instantiate(cfg.data[name], num_pairs=1) for name in ("train", "val", "test")}
    for ds in splits.values():
        assert ds.hardness is not None and not ds.hardness.neutral
        assert ds.rotation_deg == (5.0, 90.0)
    assert splits["train"].hardness == splits["val"].hardness == splits["test"].hardness
    assert splits["train"].textures == splits["val"].textures
    assert not set(splits["train"].textures) & set(splits["test"].textures)


@pytest.mark.parametrize("hard", [True, False])
def test_tiny_caches_of_the_preset_and_the_benchmark_check(tmp_path: Path, stub_matcher: type,
                                                           hard: bool) -> None:
    hardness = {"blur_sigma": [1.0, 1.0], "occluders": [1, 1]} if hard else None
    ds = RenderedTwoView("test", seed=0, num_pairs=3, image_size=SIZE, rotation_deg=ORBIT,
                         hardness=hardness)
    root = tmp_path / "test"
    config = {"matcher": {"name": "stub"},
              "dataset": {"split": "test", **({"hardness": hardness} if hard else {})}}
    build_match_cache(root, ds, stub_matcher(ds), config, shard_size=2, num_gt=64,
                      progress=False)
    assert len(MatchCacheDataset(root, hardness=hard)) == 3
    assert len(MatchCacheDataset(root)) == 3
    with pytest.raises(UsageError, match=f"rendered {'with' if hard else 'without'} a "
                                         "hardness, benchmark b needs them"):
        MatchCacheDataset(root, hardness=not hard, name="b")


@pytest.mark.parametrize("experiment", [f"rendered_{m}_hard_{h}" for m in ("lg", "sift")
                                        for h in ("ihls", "dfe", "gradransac")])
def test_hard_experiments_compose_and_refuse_a_plain_cache(experiment: str,
                                                           stub_match_cache: Path) -> None:
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", [f"experiment={experiment}",
                                f"data.match_cache_dir={stub_match_cache}"])
    bench = experiment.rsplit("_", 1)[0]
    assert cfg.final_eval.benchmarks == [bench] and cfg.data.val.num_pairs == 200
    assert cfg.benchmark.name == bench
    module = instantiate(cfg.module)
    assert tuple(module.head.tau_schema) == tuple(
        MatchCacheDataset(stub_match_cache / "train").tau_schema)
    with pytest.raises(UsageError, match="rendered without a hardness, benchmark "
                                         f"{bench} needs them with"):
        MatchCacheDataset(**{k: v for k, v in cfg.benchmark.dataset.items() if k != "_target_"})
