#!/usr/bin/env python
"""Fetch the public LoFTR index files of MegaDepth-1500 and ScanNet-1500.

The files are the ones the LoFTR repository ships under ``assets/``; they are written to
``<dest>/megadepth_test_1500_scene_info/`` and ``<dest>/scannet_test_1500/``. Each file is
checked against a pinned SHA-256 and then loaded (npz, pickle, text or JSON) before it is
moved into place, so a half-written file, an HTML error page or a Git LFS pointer never
ends up in ``dest``. Images and depths are not fetched: see data/README.md.

Usage:
    python scripts/fetch_data.py                      # download into data/index/
    python scripts/fetch_data.py --from-dir /path/to/loftr_index --dest /tmp/index  # offline copy
    python scripts/fetch_data.py --dry-run
"""

from __future__ import annotations

import argparse
import hashlib
import http.client
import io
import json
import pickle
import shutil
import sys
import urllib.error
import urllib.request
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

BASE_URL = "https://raw.githubusercontent.com/zju3dv/LoFTR/master/assets"
DEFAULT_DEST = Path(__file__).resolve().parents[1] / "data" / "index"

MD, SN = "megadepth_test_1500_scene_info", "scannet_test_1500"
# folder -> file name -> SHA-256 of the LoFTR release file.
SHA256: dict[str, dict[str, str]] = {
    MD: {
        "megadepth_test_1500.txt": (
            "48312fd46af19e366dc7c6fad60e4e47fbff8935deb00e7b4da925d4c5ec5f2d"
        ),
        "0015_0.1_0.3.npz": "d441df1d380b2ed34449b944d9f13127e695542fa275098d38a6298835672f22",
        "0015_0.3_0.5.npz": "5f34b5231d04a84d84378c671dd26854869663b5eafeae2ebaf624a279325139",
        "0022_0.1_0.3.npz": "ba46e6b9ec291fc7271eb9741d5c75ca04b83d3d7281e049815de9cb9024f4d9",
        "0022_0.3_0.5.npz": "1f4465da174b96deba61e5328886e4f2e687d34b890efca69e0c838736f8ae12",
        "0022_0.5_0.7.npz": "684ae10f03001917c3ca0d12d441f372ce3c7e6637bd1277a3cda60df4207fe9",
    },
    SN: {
        "test.npz": "b982b9c1f762e7d31af552ecc1ccf1a6add013197f74ec69c84a6deaa6f580ad",
        "intrinsics.npz": "25ac102c69e2e4e2f0ab9c0d64f4da2b815e0901630768bdfde30080ced3605c",
        "scannet_test.txt": "c21a72c24b6f02d8547312155a5f7cb7b12495a54d63096fde94a10587a932b0",
        "statistics.json": "60749792f9b13c6319c3586f46e2b9dde331adeb5bf44c78c7d092f23741b44b",
    },
}
BENCHMARKS = {"megadepth": MD, "scannet": SN}
SCENE_INFO_KEYS = {"image_paths", "depth_paths", "intrinsics", "poses", "pair_infos"}


class FetchError(RuntimeError):
    """A file could not be fetched or failed verification."""


class _NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays and builtins only, so a tampered file cannot run code."""

    _ALLOWED = {"_reconstruct", "ndarray", "dtype", "scalar"}

    def find_class(self, module: str, name: str) -> Any:
        if module.split(".")[0] == "numpy" and name in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_loadable(path: Path, name: str) -> None:
    """Raise FetchError unless ``path`` parses as the kind of file ``name`` is."""
    data = path.read_bytes()
    try:
        if name.endswith(".txt"):
            lines = data.decode("utf-8").split()
            if not lines:
                raise ValueError("empty list file")
        elif name.endswith(".json"):
            json.loads(data.decode("utf-8"))
        elif data[:2] == b"PK":  # a real npz (zip) archive: ScanNet
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            if name == "test.npz" and not (
                arrays["name"].shape[1:] == (4,) and arrays["rel_pose"].shape[1:] == (12,)
            ):
                raise ValueError("test.npz needs name (P, 4) and rel_pose (P, 12)")
            if name == "intrinsics.npz" and any(v.shape != (3, 3) for v in arrays.values()):
                raise ValueError("intrinsics.npz needs a 3x3 K per scene")
        else:  # MegaDepth scene info: a pickled dict saved under a .npz name
            info = _NumpyOnlyUnpickler(io.BytesIO(data)).load()
            if not isinstance(info, dict) or not SCENE_INFO_KEYS <= set(info):
                raise ValueError(f"scene info needs keys {sorted(SCENE_INFO_KEYS)}")
    except Exception as e:  # any parse failure (zip, pickle, key, shape) means a bad file
        raise FetchError(f"{path} is not a valid {name}: {e}") from e


def _verify(path: Path, folder: str, name: str, check_hash: bool) -> None:
    if check_hash:
        got, want = _sha256(path), SHA256[folder][name]
        if got != want:
            raise FetchError(
                f"checksum mismatch for {folder}/{name}: got {got}, expected {want}. "
                "Re-run, or pass --no-checksum if the upstream file changed on purpose."
            )
    _check_loadable(path, name)


def _download(url: str, out: Path, timeout: float) -> None:
    with out.open("wb") as f:
        try:
            with urllib.request.urlopen(url, timeout=timeout) as r:
                total = int(r.headers.get("Content-Length") or 0) or None
                bar = tqdm(total=total, unit="B", unit_scale=True, desc=out.stem, leave=False)
                with bar:
                    for chunk in iter(lambda: r.read(1 << 16), b""):
                        f.write(chunk)
                        bar.update(len(chunk))
        except (urllib.error.URLError, http.client.HTTPException, TimeoutError, OSError) as e:
            raise FetchError(
                f"could not download {url}: {getattr(e, 'reason', e)}. Check your network "
                "connection, or copy the files from a local folder with --from-dir PATH."
            ) from e


def select(benchmarks: Iterable[str]) -> list[tuple[str, str]]:
    """The (folder, file name) entries of the chosen benchmarks, in a fixed order."""
    wanted = set(benchmarks)
    if unknown := wanted - set(BENCHMARKS):
        raise ValueError(f"unknown benchmarks {sorted(unknown)}; choose from {list(BENCHMARKS)}")
    folders = [BENCHMARKS[b] for b in BENCHMARKS if b in wanted]
    return [(folder, name) for folder in folders for name in SHA256[folder]]


def fetch(
    dest: Path,
    benchmarks: Iterable[str] = tuple(BENCHMARKS),
    from_dir: Path | None = None,
    base_url: str = BASE_URL,
    force: bool = False,
    check_hash: bool = True,
    timeout: float = 30.0,
) -> list[Path]:
    """Fetch, verify and install the index files; already valid files are kept.

    Returns:
        The installed paths, one per selected file.

    Raises:
        FetchError: on a network failure, a missing source file or a failed check.
    """
    installed = []
    for folder, name in tqdm(select(benchmarks), desc="index files", unit="file"):
        target = dest / folder / name
        if target.exists() and not force:
            try:
                _verify(target, folder, name, check_hash)
                installed.append(target)
                continue
            except FetchError:
                pass  # stale or broken: fetch it again
        target.parent.mkdir(parents=True, exist_ok=True)
        part = target.with_name(target.name + ".part")
        try:
            if from_dir is not None:
                src = from_dir / folder / name
                if not src.is_file():
                    raise FetchError(f"{src} not found (expected {folder}/{name} in --from-dir)")
                shutil.copyfile(src, part)
            else:
                _download(f"{base_url}/{folder}/{name}", part, timeout)
            _verify(part, folder, name, check_hash)
            part.replace(target)
        finally:
            part.unlink(missing_ok=True)
        installed.append(target)
    return installed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dest", type=Path, default=DEFAULT_DEST, help="default: data/index")
    p.add_argument("--benchmark", choices=[*BENCHMARKS, "all"], default="all", help="default: all")
    p.add_argument("--from-dir", type=Path, help="copy from this local folder, no network")
    p.add_argument("--base-url", default=BASE_URL, help=f"default: {BASE_URL}")
    p.add_argument("--dry-run", action="store_true", help="list what would be fetched")
    p.add_argument("--force", action="store_true", help="re-fetch files already present")
    p.add_argument("--no-checksum", action="store_true", help="skip the SHA-256 check")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds per request")
    args = p.parse_args(argv)

    benchmarks = list(BENCHMARKS) if args.benchmark == "all" else [args.benchmark]
    if args.dry_run:
        src = str(args.from_dir) if args.from_dir else args.base_url
        for folder, name in select(benchmarks):
            print(f"{src}/{folder}/{name} -> {args.dest / folder / name}")
        return 0
    try:
        paths = fetch(
            args.dest,
            benchmarks,
            args.from_dir,
            args.base_url,
            args.force,
            not args.no_checksum,
            args.timeout,
        )
    except FetchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"{len(paths)} index files ready under {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
