"""python -m twoview.demo on the Middlebury Motorcycle pair (rectified: R = I, t along x)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from twoview import demo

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
    assert set(res) == {"estimator", "n_matches", "err_R", "err_t", "F", "R", "t"}
    assert res["estimator"] == estimator and res["n_matches"] > 500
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
    with pytest.raises(SystemExit, match="--K0"):
        demo.main(["a.png", "b.png"])
    with pytest.raises(ValueError, match="fx,fy,cx,cy"):
        demo.parse_intrinsics("1,2,3")
