"""Two-view demo: SIFT matches + one estimator on an image pair, with a match figure.

    python -m twoview.demo                                    # Middlebury Motorcycle
    python -m twoview.demo a.jpg b.jpg --K0 fx,fy,cx,cy --K1 fx,fy,cx,cy --estimator ihls

Without images it uses ``skimage.data.stereo_motorcycle()``, a rectified stereo pair
(Middlebury 2014, down-sampled 4x) whose calibration its docstring gives: focal 994.978 px,
principal point (311.193, 254.877) in the left image, shifted by dx = 31.086 px in the
right one. Ground truth: R = I and t along x (the left camera is view 0), so the pose error
is printed; for your own rectified pair pass ``--rectified`` to get it too.

Prints F, R, t (and err_R, err_t in degrees), saves ``--png`` (inlier matches and a few
epipolar lines) and, with ``--out``, writes ``{estimator, n_matches, err_R, err_t, F, R, t}``
as JSON (failed estimates and unknown errors are ``null``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from twoview.estimators import available_estimators, build
from twoview.geometry import relative_pose_error, sampson_distance
from twoview.models.matchers import SIFTMatcher

__all__ = ["MOTORCYCLE_CALIBRATION", "main", "motorcycle_pair", "parse_intrinsics", "run_demo",
           "save_match_figure"]

MOTORCYCLE_CALIBRATION = {"f": 994.978, "cx": 311.193, "cy": 254.877, "dx": 31.086}
"""From ``help(skimage.data.stereo_motorcycle)``: valid for the down-sampled images."""


def _K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def motorcycle_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Motorcycle pair as grayscale uint8 (500, 741) images and its two (3, 3) K."""
    import skimage.data

    left, right, _ = skimage.data.stereo_motorcycle()
    c = MOTORCYCLE_CALIBRATION
    gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in (left, right)]
    return (gray[0], gray[1], _K(c["f"], c["f"], c["cx"], c["cy"]),
            _K(c["f"], c["f"], c["cx"] + c["dx"], c["cy"]))


def parse_intrinsics(text: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` -> (3, 3) K.

    Raises:
        ValueError: unless four finite numbers with positive focals are given.
    """
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as err:
        raise ValueError(f"intrinsics must be 'fx,fy,cx,cy', got {text!r}") from err
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals) or min(vals[:2]) <= 0:
        raise ValueError(f"intrinsics must be 'fx,fy,cx,cy' with positive focals, got {text!r}")
    return _K(*vals)


def _unit_F(F: np.ndarray) -> np.ndarray:
    F = F / max(float(np.linalg.norm(F)), 1e-300)
    return F * np.sign(F.flat[np.argmax(np.abs(F))])


def _fundamental(res: Any, K0: np.ndarray, K1: np.ndarray) -> np.ndarray | None:
    if res.F is not None:
        return _unit_F(np.asarray(res.F, dtype=np.float64))
    if res.E is not None:
        return _unit_F(np.linalg.solve(K1.T, res.E) @ np.linalg.inv(K0))
    return None


def run_demo(
    image0: np.ndarray, image1: np.ndarray, K0: np.ndarray, K1: np.ndarray, *,
    estimator: str = "magsac_px", matcher: SIFTMatcher | None = None,
    gt: tuple[np.ndarray, np.ndarray] | None = None, inlier_px: float = 2.0,
) -> dict[str, Any]:
    """Match a pair with SIFT and estimate its relative pose.

    Args:
        image0, image1: (H, W) uint8 grayscale images.
        K0, K1: (3, 3) intrinsics.
        estimator: a registered estimator name.
        matcher: the matcher (default ``SIFTMatcher()``).
        gt: optional ground truth ``(R (3, 3), t (3,))`` with X1 = R X0 + t.
        inlier_px: Sampson distance (pixels, under the estimated F) of the matches drawn
            and counted as inliers.

    Returns:
        dict with ``estimator``, ``n_matches``, ``n_inliers``, ``err_R``, ``err_t`` (degrees,
        None without ground truth or on failure), ``F`` (3, 3) unit Frobenius norm, ``R``,
        ``t`` (None on failure), ``x0``, ``x1`` (N, 2) matches and ``inliers`` (N,) bool.
    """
    matcher = matcher or SIFTMatcher()
    matches = matcher(image0, image1)
    x0 = matches.kpts0.double().numpy()
    x1 = matches.kpts1.double().numpy()
    res = build(estimator)(x0, x1, K0, K1, matches.tau.double().numpy())
    F = _fundamental(res, K0, K1) if res.success else None
    inliers = np.zeros(len(x0), dtype=bool)
    if F is not None and len(x0):
        d = sampson_distance(torch.from_numpy(x0)[None], torch.from_numpy(x1)[None],
                             torch.from_numpy(F)[None])[0].numpy()
        inliers = d < inlier_px
    err_R = err_t = None
    if gt is not None and res.success:
        e_R, e_t = relative_pose_error(
            torch.as_tensor(res.R, dtype=torch.float64)[None],
            torch.as_tensor(res.t, dtype=torch.float64)[None],
            torch.as_tensor(gt[0], dtype=torch.float64)[None],
            torch.as_tensor(gt[1], dtype=torch.float64)[None])
        err_R, err_t = float(e_R[0]), float(e_t[0])
    return {"estimator": estimator, "n_matches": int(len(x0)), "n_inliers": int(inliers.sum()),
            "err_R": err_R, "err_t": err_t, "F": F,
            "R": None if not res.success else np.asarray(res.R),
            "t": None if not res.success else np.asarray(res.t), "success": bool(res.success),
            "x0": x0, "x1": x1, "inliers": inliers}


def _line_ends(line: np.ndarray, w: int, h: int) -> np.ndarray | None:
    """End points (2, 2) of the line a u + b v + c = 0 inside [0, w] x [0, h], or None."""
    a, b, c = line
    pts = []
    if abs(b) > 1e-12:
        pts += [(u, -(a * u + c) / b) for u in (0.0, float(w))]
    if abs(a) > 1e-12:
        pts += [(-(b * v + c) / a, v) for v in (0.0, float(h))]
    pts = [p for p in pts if -1e-6 <= p[0] <= w + 1e-6 and -1e-6 <= p[1] <= h + 1e-6]
    return np.array(pts[:2]) if len(pts) >= 2 else None


def save_match_figure(
    path: str | Path, image0: np.ndarray, image1: np.ndarray, x0: np.ndarray,
    x1: np.ndarray, inliers: np.ndarray, F: np.ndarray | None, *, max_matches: int = 150,
    n_lines: int = 8, title: str = "",
) -> Path:
    """Side-by-side PNG of (a subsample of) the inlier matches and a few epipolar lines.

    Args:
        path: output PNG.
        image0, image1: (H, W) grayscale images.
        x0, x1: (N, 2) matches in pixels.
        inliers: (N,) bool, the matches to draw.
        F: (3, 3) fundamental matrix (x1^T F x0 = 0) for the epipolar lines, or None.
        max_matches: at most this many matches are drawn (evenly spaced by index).
        n_lines: epipolar lines drawn in each image, for inliers spread over image 0.
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h0, w0 = image0.shape[:2]
    h1, w1 = image1.shape[:2]
    canvas = np.zeros((max(h0, h1), w0 + w1), dtype=np.uint8)
    canvas[:h0, :w0], canvas[:h1, w0:] = image0, image1
    fig, ax = plt.subplots(figsize=(12, 12 * canvas.shape[0] / canvas.shape[1] + 0.6))
    ax.imshow(canvas, cmap="gray", vmin=0, vmax=255)
    idx = np.flatnonzero(inliers)
    draw = idx[np.linspace(0, idx.size - 1, min(max_matches, idx.size)).astype(int)] \
        if idx.size else idx
    for i in draw:
        ax.plot([x0[i, 0], x1[i, 0] + w0], [x0[i, 1], x1[i, 1]], "-", color="lime", lw=0.6)
    ax.scatter(x0[draw, 0], x0[draw, 1], s=3, c="yellow")
    ax.scatter(x1[draw, 0] + w0, x1[draw, 1], s=3, c="yellow")
    if F is not None and idx.size:
        pick = idx[np.argsort(x0[idx, 1], kind="stable")]
        pick = pick[np.linspace(0, pick.size - 1, min(n_lines, pick.size)).astype(int)]
        for i in pick:
            for line, w, h, off in ((F @ np.append(x0[i], 1.0), w1, h1, w0),
                                    (F.T @ np.append(x1[i], 1.0), w0, h0, 0)):
                ends = _line_ends(line, w, h)
                if ends is not None:
                    ax.plot(ends[:, 0] + off, ends[:, 1], "-", color="red", lw=0.8)
    ax.set_axis_off()
    ax.set_title(title or f"{idx.size} inliers (green), epipolar lines (red)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def _fmt(a: np.ndarray | None) -> str:
    if a is None:
        return "  (failed)"
    return np.array2string(np.asarray(a), precision=6, suppress_small=False, prefix="  ")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m twoview.demo", description=__doc__.split("\n")[0])
    p.add_argument("images", nargs="*", metavar="IMG", help="two images (default: Motorcycle)")
    p.add_argument("--K0", help="intrinsics of image 0: fx,fy,cx,cy")
    p.add_argument("--K1", help="intrinsics of image 1: fx,fy,cx,cy (default: K0)")
    p.add_argument("--estimator", default="magsac_px",
                   help=f"one of {', '.join(available_estimators())} (default magsac_px)")
    p.add_argument("--max-keypoints", type=int, default=4096)
    p.add_argument("--ratio", type=float, default=0.8, help="Lowe's ratio threshold")
    p.add_argument("--no-mutual", action="store_true", help="skip the mutual NN check")
    p.add_argument("--rectified", action="store_true",
                   help="your pair is rectified: ground truth R = I, t along x")
    p.add_argument("--png", default="demo_matches.png", help="match figure (PNG)")
    p.add_argument("--out", help="write the result as JSON")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (0 also when the estimate fails)."""
    args = _parser().parse_args(argv)
    if args.estimator not in available_estimators() or args.estimator == "learned":
        sys.exit(f"demo: unknown estimator {args.estimator!r}; choose from "
                 f"{', '.join(n for n in available_estimators() if n != 'learned')}")
    if args.images:
        if len(args.images) != 2 or args.K0 is None:
            sys.exit("demo: give two images and --K0 fx,fy,cx,cy (and --K1 if it differs)")
        try:
            K0 = parse_intrinsics(args.K0)
            K1 = parse_intrinsics(args.K1) if args.K1 else K0
        except ValueError as err:
            sys.exit(f"demo: {err}")
        images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in args.images]
        for p, im in zip(args.images, images):
            if im is None:
                sys.exit(f"demo: cannot read image {p}")
        image0, image1 = images
        rectified, name = args.rectified, " / ".join(Path(p).name for p in args.images)
    else:
        image0, image1, K0, K1 = motorcycle_pair()
        rectified, name = True, "Middlebury Motorcycle (skimage.data.stereo_motorcycle)"
    gt = (np.eye(3), np.array([-1.0, 0.0, 0.0])) if rectified else None
    matcher = SIFTMatcher(max_keypoints=args.max_keypoints, ratio=args.ratio,
                          mutual=not args.no_mutual)
    out = run_demo(image0, image1, K0, K1, estimator=args.estimator, matcher=matcher, gt=gt)
    print(f"pair: {name}")
    print(f"estimator: {out['estimator']}  matches: {out['n_matches']}  "
          f"inliers (Sampson < 2 px): {out['n_inliers']}")
    print(f"F (unit Frobenius norm) =\n  {_fmt(out['F'])}")
    print(f"R =\n  {_fmt(out['R'])}")
    print(f"t = {_fmt(out['t'])}")
    if out["err_R"] is not None:
        print(f"pose error: err_R = {out['err_R']:.3f} deg, err_t = {out['err_t']:.3f} deg")
    elif gt is not None:
        print("pose error: estimation failed")
    png = save_match_figure(args.png, image0, image1, out["x0"], out["x1"], out["inliers"],
                            out["F"], title=f"{name}: {args.estimator}, "
                            f"{out['n_inliers']}/{out['n_matches']} inliers")
    print(f"wrote {png}")
    if args.out:
        keys = ("estimator", "n_matches", "err_R", "err_t", "F", "R", "t")
        data = {k: (out[k].tolist() if isinstance(out[k], np.ndarray) else out[k]) for k in keys}
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
