"""python -m twoview.demo on the Middlebury Motorcycle pair (rectified: R = I, t along x)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from twoview import demo
from twoview.estimators import ESTIMATORS
from twoview.estimators.pretrained import PRETRAINED
from twoview.models.matchers.pretrained import INSTALL, WEIGHTS, weights_dir

try:
    HAVE_WEIGHTS = all((weights_dir() / name).is_file() for name in WEIGHTS)
except FileNotFoundError:
    HAVE_WEIGHTS = False

# x1^T F x0 = v1 - v0 for a rectified pair (same fy and cy in both views)
F_RECTIFIED = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]) / np.sqrt(2)


@pytest.mark.parametrize("estimator", ["magsac_px", "ihls"])
def test_demo_motorcycle(tmp_path: Path, estimator: str, capsys: pytest.CaptureFixture) -> None:
    png, out = tmp_path / "matches.png", tmp_path / "result.json"
    assert demo.main(["--estimator", estimator, "--png", str(png), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "err_R" in stdout and "F (unit Frobenius norm)" in stdout
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = json.loads(out.read_text())
    assert set(res) == {"matcher", "estimator", "n_matches", "n_inliers", "err_R", "err_t", "F",
                        "R", "t"}
    assert res["estimator"] == estimator and res["matcher"] == "sift"
    assert res["n_matches"] > 500 and 0 < res["n_inliers"] <= res["n_matches"]
    assert res["err_R"] < 1.0 and res["err_t"] < 3.0
    R, t, F = (np.asarray(res[k]) for k in ("R", "t", "F"))
    assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 1.0
    assert np.degrees(np.arccos(abs(t[0]) / np.linalg.norm(t))) < 3.0  # t = +-x
    # F structure: [[0,0,0],[0,0,-1],[0,1,0]] up to scale and sign, in coordinates centred
    # and scaled to [-1, 1] (pixel-unit entries are not comparable: F[2, 2] = 0.07 is a
    # 0.1 px vertical offset)
    Tn_inv = np.array([[370.5, 0.0, 370.5], [0.0, 370.5, 250.0], [0.0, 0.0, 1.0]])
    Fn = Tn_inv.T @ F @ Tn_inv
    Fn = Fn / np.linalg.norm(Fn) * np.sign(Fn[2, 1])
    np.testing.assert_allclose(Fn, F_RECTIFIED, atol=0.01)
    # epipolar lines are horizontal: the epipole is (far) along x
    e0 = np.linalg.svd(F)[2][-1]
    assert abs(e0[1]) < 0.02 * abs(e0[0]) and abs(e0[2]) * 741 < 0.1 * abs(e0[0])
    lines = F @ np.array([[u, v, 1.0] for u in (0, 370, 740) for v in (0, 250, 499)]).T
    assert np.max(np.abs(lines[0] / lines[1])) < 0.01  # slope of a u + b v + c = 0


def test_demo_rejects_bad_arguments() -> None:
    with pytest.raises(SystemExit, match="unknown estimator"):
        demo.main(["--estimator", "nope"])
    with pytest.raises(SystemExit, match=r"^demo: dfe needs --ckpt \(a checkpoint, or "
                                         r"pretrained:NAME for learned\)$"):
        demo.main(["--matcher", "disk_lightglue", "--estimator", "dfe"])
    with pytest.raises(SystemExit, match="unknown matcher"):
        demo.main(["--matcher", "superpoint"])
    with pytest.raises(SystemExit, match="--K0"):
        demo.main(["--image0", "a.png", "--image1", "b.png"])
    with pytest.raises(SystemExit, match="--image1"):
        demo.main(["--image0", "a.png", "--K0", "1,1,0,0"])
    with pytest.raises(SystemExit, match="cannot read image"):
        demo.main(["--image0", "a.png", "--image1", "b.png", "--K0", "1,1,0,0"])
    with pytest.raises(ValueError, match="fx,fy,cx,cy"):
        demo.parse_intrinsics("1,2,3")


def test_estimator_names_come_from_the_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    names = demo.estimator_names()
    assert {"ransac", "magsac_px", "ihls"} <= set(names) and "learned" not in names
    monkeypatch.setitem(ESTIMATORS, "demo_probe", ESTIMATORS["ransac"])
    assert "demo_probe" in demo.estimator_names()


@pytest.mark.skipif(not HAVE_WEIGHTS, reason=f"LightGlue weights missing: {INSTALL}")
@pytest.mark.parametrize(("matcher", "estimator"), [
    ("aliked_lightglue", "magsac_px"), ("aliked_lightglue", "learned"),
    pytest.param("disk_lightglue", "learned", marks=pytest.mark.slow)])
def test_demo_lightglue_on_given_images(tmp_path: Path, matcher: str, estimator: str,
                                        capsys: pytest.CaptureFixture) -> None:
    """--image0/--image1 with --K0/--K1: a small copy of the Motorcycle pair, matched by a
    LightGlue matcher; ``--estimator learned`` without --ckpt runs its shipped head."""
    left, right, K0, K1 = demo.motorcycle_pair(colour=True)
    paths = []
    for name, im in (("l.png", left), ("r.png", right)):
        small = cv2.resize(im, (370, 250), interpolation=cv2.INTER_AREA)
        paths.append(tmp_path / name)
        cv2.imwrite(str(paths[-1]), cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
    intr = [f"{K[0, 0] / 2},{K[1, 1] / 2},{(K[0, 2] + 0.5) / 2 - 0.5},{(K[1, 2] + 0.5) / 2 - 0.5}"
            for K in (K0, K1)]
    png, out = tmp_path / "m.png", tmp_path / "result.json"
    assert demo.main(["--matcher", matcher, "--estimator", estimator,
                      "--max-keypoints", "512", "--image0", str(paths[0]), "--image1",
                      str(paths[1]), "--K0", intr[0], "--K1", intr[1], "--rectified",
                      "--png", str(png), "--out", str(out)]) == 0
    shipped = f"the shipped head pretrained:{matcher}" in capsys.readouterr().out
    assert shipped == (estimator == "learned")
    res = json.loads(out.read_text())
    assert res["matcher"] == matcher and res["n_matches"] > 200
    assert res["err_R"] < 1.0 and res["err_t"] < 3.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_learned_without_a_shipped_head_needs_a_checkpoint(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(PRETRAINED, "disk_lightglue")
    with pytest.raises(SystemExit, match="^demo: learned needs --ckpt .*no head ships for "
                                         "matcher disk_lightglue$"):
        demo.main(["--matcher", "disk_lightglue", "--estimator", "learned"])
    with pytest.raises(SystemExit, match="^demo: unknown estimator 'lerned'"):
        demo.main(["--matcher", "disk_lightglue", "--estimator", "lerned"])


def test_demo_learned_with_sift_runs_the_shipped_sift_head(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "result.json"
    assert demo.main(["--estimator", "learned", "--out", str(out)]) == 0
    assert "the shipped head pretrained:sift" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["estimator"] == "learned" and res["matcher"] == "sift"
    assert res["err_R"] < 1.0 and res["err_t"] < 3.0


def test_demo_runs_a_trained_head_and_refuses_a_foreign_tau_schema(
        tmp_path: Path, save_checkpoint) -> None:
    """--ckpt: a learned head through the demo; a head trained on synthetic tau refuses
    SIFT's tau in one line instead of reading it as its own channels."""
    from hydra import compose, initialize_config_dir

    from twoview.lit import GeometryHeadModule

    conf = Path(__file__).resolve().parents[2] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "model.g_init.widths=[8]", "model.g_ref.widths=[8]", "model/start=eight_point"])
    ckpt = save_checkpoint(GeometryHeadModule(model=cfg.module.model, loss=cfg.module.loss),
                           tmp_path / "head.ckpt")
    with pytest.raises(SystemExit, match="^demo: .*tau"):
        demo.main(["--estimator", "learned", "--ckpt", str(ckpt),
                   "--png", str(tmp_path / "b.png")])


def test_the_demo_draws_the_returned_pose() -> None:
    """The demo's F, inliers and epipolar lines come from the estimate whose error it prints:
    with the learned estimator's pose steps, the pose's F (not the start's)."""
    from twoview.data import SYNTHETIC_TAU_SCHEMA, SyntheticTwoView
    from twoview.estimators import build
    from twoview.geometry import fundamental_from_essential, skew
    from twoview.models import INIT_CHANNELS, REF_CHANNELS, GeometryHead, IHLSSolver, WeightNet
    from twoview.models.matchers import Matches

    item = SyntheticTwoView("synthetic_hard", seed=0, num_pairs=1)[0]
    n = int(item["mask"].sum())

    class PairMatcher:
        def __call__(self, image0, image1):
            return Matches(item["x0"][:n].float(), item["x1"][:n].float(),
                           torch.zeros(n, dtype=torch.int64), item["tau"][:n].float(),
                           tau_schema=SYNTHETIC_TAU_SCHEMA)

    torch.manual_seed(0)
    head = GeometryHead(WeightNet(INIT_CHANNELS, (8,)), WeightNet(REF_CHANNELS, (8,)),
                        IHLSSolver(max_iters=20), iterations=1)
    est = build("learned", head=head, start="poselib", schedule=["pose", "pose"])
    image = np.zeros((48, 64), dtype=np.uint8)
    K0, K1 = item["K0"].double().numpy(), item["K1"].double().numpy()
    out = demo.run_demo(image, image, K0, K1, estimator=est, matcher=PairMatcher())
    assert out["success"]
    E = skew(torch.as_tensor(out["t"])[None]) @ torch.as_tensor(out["R"])[None]
    F = fundamental_from_essential(E, torch.as_tensor(K0)[None], torch.as_tensor(K1)[None])[0]
    F = (F / F.norm()).numpy()
    F *= np.sign(F.flat[np.abs(F).argmax()])
    np.testing.assert_allclose(out["F"], F, atol=1e-10)
    start_only = build("learned", head=head, start="poselib", schedule=[]).estimate_batch(
        {"x0": item["x0"][None, :n].double(), "x1": item["x1"][None, :n].double(),
         "tau": item["tau"][None, :n], "mask": torch.ones(1, n, dtype=torch.bool),
         "K0": item["K0"][None].double(), "K1": item["K1"][None].double()})[0]
    assert not np.allclose(np.abs(start_only.F / np.linalg.norm(start_only.F)),
                           np.abs(out["F"]), atol=1e-6)
