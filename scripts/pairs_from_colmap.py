#!/usr/bin/env python
"""Write the pairs.npz of benchmark=pairs from a COLMAP sparse model.

Usage:
    python scripts/pairs_from_colmap.py MODEL_DIR --images DIR/images [--out DIR/pairs.npz]
        [--min-covisible 100] [--min-rot-deg 0] [--max-rot-deg 180] [--max-pairs N --seed 0]

MODEL_DIR holds cameras, images and points3D (.bin or .txt; both: the .bin files).
--images is the image folder COLMAP ran on: the model's image names are relative to it, and
they become im0 / im1 as they are. Every selected image must exist there. benchmark=pairs
reads DIR/pairs.npz and DIR/images/, so the default --out is pairs.npz beside that folder;
then run python eval.py benchmark=pairs data.root=DIR.

A pair is kept when its two images share at least --min-covisible 3D points and its GT
rotation lies in [--min-rot-deg, --max-rot-deg]; --max-pairs then draws a seeded random
subsample (--seed), kept in order. Only pinhole cameras are accepted: PINHOLE,
SIMPLE_PINHOLE, and SIMPLE_RADIAL / RADIAL / OPENCV / FULL_OPENCV with all distortion
parameters exactly 0. A camera with distortion is refused: undistort the model first
(colmap image_undistorter writes PINHOLE cameras and undistorted images).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twoview.data.colmap import read_model, select_pairs
from twoview.data.pairs_file import write_pairs_npz

PROG = "pairs_from_colmap.py"


def main(argv: list[str] | None = None) -> Path:
    doc = __doc__.split("\n\n", 2)
    parser = argparse.ArgumentParser(prog=PROG, description=doc[0], epilog=doc[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", type=Path, metavar="MODEL_DIR",
                        help="COLMAP sparse model folder (e.g. sparse/0)")
    parser.add_argument("--images", type=Path, required=True, metavar="DIR",
                        help="the image folder the model's image names are relative to")
    parser.add_argument("--out", type=Path, default=None, metavar="FILE",
                        help="pairs file to write (default: pairs.npz beside --images)")
    parser.add_argument("--min-covisible", type=int, default=100,
                        help="least number of 3D points both images see (default 100)")
    parser.add_argument("--min-rot-deg", type=float, default=0.0,
                        help="least GT rotation angle in degrees (default 0)")
    parser.add_argument("--max-rot-deg", type=float, default=180.0,
                        help="largest GT rotation angle in degrees (default 180)")
    parser.add_argument("--max-pairs", type=int, default=None,
                        help="keep a seeded random subsample of this many pairs (default all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of --max-pairs (default 0)")
    parser.add_argument("--scene", default=None, help="store this scene name for every pair")
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else args.images.parent / "pairs.npz"
    try:
        if not args.images.is_dir():
            raise FileNotFoundError(f"image folder not found: {args.images}")
        model = read_model(args.model)
        pairs = select_pairs(model, min_covisible=args.min_covisible,
                             min_rot_deg=args.min_rot_deg, max_rot_deg=args.max_rot_deg,
                             max_pairs=args.max_pairs, seed=args.seed)
        for name in sorted(set(pairs["im0"].tolist()) | set(pairs["im1"].tolist())):
            if not (args.images / name).is_file():
                raise FileNotFoundError(f"image {name} of the model is not in {args.images}")
        if args.scene is not None:
            pairs["scene"] = [args.scene] * len(pairs["im0"])
        write_pairs_npz(out, pairs)
    except (FileNotFoundError, ValueError) as err:
        sys.exit(f"{PROG}: {err}")
    print(f"wrote {len(pairs['im0'])} pairs of {len(model.images)} images to {out}")
    if (out.parent / "images").resolve() == args.images.resolve():
        print(f"evaluate with: python eval.py benchmark=pairs data.root={out.parent}")
    else:
        print(f"note: benchmark=pairs reads images from {out.parent / 'images'}; make it "
              f"{args.images} (or a link to it), or move {out.name} beside that folder")
    return out


if __name__ == "__main__":
    main()
