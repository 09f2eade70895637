"""Dress rehearsal of the paper rows: each MegaDepth / ScanNet row runs train.py, eval.py and
the report end to end, on tiny data in the real on-disk formats (scripts/make_rehearsal_data.py).

Each run uses the row's own experiment file; the only overrides are the data paths, the
LoFTR checkpoint, a CPU trainer, two optimiser steps, smaller images and a zero coarse
threshold (the random LoFTR weights match nothing at 0.2). What this cannot
show: accuracy on the real data and speed on GPUs (the weights are random, the data tiny).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np
import pytest
import torch
import yaml
from optional_extras import needs_extra

from twoview.data import MegaDepthDataset, ScanNetDataset
from twoview.data.depth_matches import gt_matches
from twoview.models.matchers import LoFTRMatcher

ROOT = Path(__file__).resolve().parents[2]
GENERATOR = ROOT / "scripts" / "make_rehearsal_data.py"
DATASETS = ("megadepth", "scannet")
METHODS = ("ransac", "magsac", "dfe", "gradransac", "ihls", "ihls_e2e")
ROWS = [f"{d}_{m}" for d in DATASETS for m in METHODS]
TRAINABLE = ("dfe", "gradransac", "ihls", "ihls_e2e")
ESTIMATOR = {"ransac": "ransac", "magsac": "magsac", "dfe": "dfe", "gradransac": "gradransac",
             "ihls": "learned", "ihls_e2e": "learned"}
BENCHMARK = {"megadepth": "megadepth1500", "scannet": "scannet1500"}
LOFTR = {"megadepth": "outdoor", "scannet": "indoor"}
# the smaller images: MegaDepth's longer side (padded square), ScanNet's (H, W)
TRAIN_SIZE = {"megadepth": ["data.train.image_size=160", "data.val.image_size=160"],
              "scannet": ["data.train.image_size=[120,160]", "data.val.image_size=[120,160]"]}
TEST_SIZE = {"megadepth": "benchmark.dataset.dataset.image_size=160",
             "scannet": "benchmark.dataset.dataset.image_size=[120,160]"}
TWO_STEPS = ["trainer.max_epochs=1", "++trainer.max_steps=2"]
# random LoFTR weights: no match passes the 0.2 confidence; at 0 every mutual nearest
# neighbour is a match, so the heads train and the estimators run on matches
ANY_MATCH = "matcher.coarse_threshold=0.0"


def _run(args: list[str], timeout: int = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="1")
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(args[:2])} failed:\n{proc.stderr[-4000:]}"
    return proc


@pytest.fixture(scope="session")
def rehearsal_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The tiny datasets and LoFTR checkpoints, generated once per session."""
    out = tmp_path_factory.mktemp("rehearsal_data")
    _run([str(GENERATOR), str(out)])
    return json.loads((out / "layout.json").read_text())


@pytest.fixture(scope="session")
def trained(rehearsal_data: dict[str, Any], tmp_path_factory: pytest.TempPathFactory):
    """``trained(row)``: the run dir of the row's train.py run (cached; e2e rows first train
    their head row, whose checkpoint is their ``head_weights``)."""
    cache: dict[str, Path] = {}

    def get(row: str) -> Path:
        if row not in cache:
            extra = []
            if row.endswith("_e2e"):
                head = get(row.removesuffix("_e2e")) / "checkpoints" / "last.ckpt"
                extra = [f"head_weights={head}"]
            run_dir = tmp_path_factory.mktemp(f"train_{row}")
            _train(row, rehearsal_data, run_dir, ["trainer=cpu", *extra])
            cache[row] = run_dir
        return cache[row]

    return get


def _dataset(row: str) -> tuple[str, str]:
    dataset, _, method = row.partition("_")
    return dataset, method


def _train(row: str, data: dict[str, Any], run_dir: Path, extra: list[str],
           launcher: list[str] | None = None) -> None:
    dataset, _ = _dataset(row)
    d = data[dataset]
    where = [f"hydra.run.dir={run_dir}"] if launcher is None else launcher
    _run(["train.py", *(["-m"] if launcher else []), f"experiment={row}",
          f"data.root={d['train_root']}", f"data.index={d['train_index']}",
          f"loftr_weights={data['loftr'][LOFTR[dataset]]}", *TRAIN_SIZE[dataset],
          ANY_MATCH, *TWO_STEPS, *extra, *where])


def _eval(row: str, data: dict[str, Any], out: Path, ckpt: Path | None) -> dict[str, Any]:
    dataset, method = _dataset(row)
    d = data[dataset]
    args = ["eval.py", f"experiment={row}", f"data.root={d['test_root']}",
            f"data.index={d['test_index']}", TEST_SIZE[dataset], ANY_MATCH, "progress=false",
            f"hydra.run.dir={out}"]
    if method != "ihls_e2e":  # the e2e rows take the matcher from their own checkpoint
        args.append(f"loftr_weights={data['loftr'][LOFTR[dataset]]}")
    if ckpt is not None:
        args.append(f"ckpt={ckpt}")
    _run(args)
    return json.loads((out / "results.json").read_text())


def _report_has(run_dir: Path, benchmark: str, estimator: str) -> None:
    _run(["-m", "twoview.report", str(run_dir)])
    table = (run_dir / "report" / "results.md").read_text()
    assert benchmark in table and estimator in table, table


def _check_e2e_matcher(eval_dir: Path, ckpt: Path, official: str, config: str) -> None:
    """eval.py built its matcher from the e2e checkpoint, whose matcher moved in training."""
    cfg = yaml.safe_load((eval_dir / "config_resolved.yaml").read_text())
    assert cfg["matcher"]["weights"] == str(ckpt)
    matcher = LoFTRMatcher(config, weights=cfg["matcher"]["weights"])
    trained = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
    start = torch.load(official, map_location="cpu", weights_only=True)["state_dict"]
    own = matcher.loftr.state_dict()
    assert all(torch.equal(own[k.removeprefix("matcher.loftr.")], v)
               for k, v in trained.items() if k.startswith("matcher.loftr."))
    assert any(not torch.equal(own[k.removeprefix("matcher.")], v) for k, v in start.items()
               if v.is_floating_point())


def test_rows_are_the_paper_rows() -> None:
    names = {p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml")}
    assert set(ROWS) <= names and len(ROWS) == 12


def test_slurm_local_differs_from_slurm_only_in_cluster_settings() -> None:
    folder = ROOT / "conf" / "hydra" / "launcher"
    slurm = yaml.safe_load((folder / "slurm.yaml").read_text())
    local = yaml.safe_load((folder / "slurm_local.yaml").read_text())
    cluster = {"partition", "account", "qos", "constraint", "nodes", "gpus_per_node",
               "tasks_per_node", "cpus_per_task", "mem_gb", "signal_delay_s",
               "max_num_timeout", "array_parallelism", "setup"}
    assert slurm.pop("defaults") == ["submitit_slurm"]
    assert local.pop("defaults") == ["submitit_local"]
    assert set(local) - set(slurm) == set()
    assert set(slurm) - set(local) <= cluster
    assert {k: v for k, v in slurm.items() if k not in cluster} \
        == {k: v for k, v in local.items() if k not in cluster}


@pytest.mark.slow
@pytest.mark.parametrize("row", ROWS)
def test_rehearsal_row(row: str, rehearsal_data: dict[str, Any], trained,
                       tmp_path: Path) -> None:
    dataset, method = _dataset(row)
    n_test = rehearsal_data["pairs"]["test"]
    ckpt = None
    if method in TRAINABLE:
        run_dir = trained(row)
        ckpt = run_dir / "checkpoints" / "last.ckpt"
        assert ckpt.is_file()
    result = _eval(row, rehearsal_data, tmp_path / "eval", ckpt)
    assert result["n_pairs"] == n_test
    assert result["benchmark"] == BENCHMARK[dataset]
    assert result["estimator"] == ESTIMATOR[method]
    assert result["failures"] < n_test  # the estimator ran on matches, at least once
    _report_has(tmp_path / "eval", BENCHMARK[dataset], ESTIMATOR[method])
    if method == "ihls_e2e":
        _check_e2e_matcher(tmp_path / "eval", ckpt, rehearsal_data["loftr"][LOFTR[dataset]],
                           LOFTR[dataset])


def _val_pair_counts(run_dir: Path) -> list[float]:
    rows = list(csv.DictReader((run_dir / "csv" / "version_0" / "metrics.csv").open()))
    return [float(r["val/n_pairs"]) for r in rows if r.get("val/n_pairs")]


@pytest.mark.slow
@pytest.mark.parametrize("row", ["megadepth_ihls", "scannet_ihls_e2e"])
def test_rehearsal_ddp_sim(row: str, rehearsal_data: dict[str, Any], trained,
                           tmp_path: Path) -> None:
    """2 gloo processes: the padded DistributedSampler must not count a val pair twice."""
    extra = ["trainer=ddp_sim"]
    if row.endswith("_e2e"):
        head = trained(row.removesuffix("_e2e")) / "checkpoints" / "last.ckpt"
        extra.append(f"head_weights={head}")
    run_dir = tmp_path / "train"
    _train(row, rehearsal_data, run_dir, extra)
    ckpt = run_dir / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()
    assert _val_pair_counts(run_dir) == [float(rehearsal_data["pairs"]["val"])]
    result = _eval(row, rehearsal_data, tmp_path / "eval", ckpt)
    assert result["n_pairs"] == rehearsal_data["pairs"]["test"]


@pytest.mark.slow
@needs_extra("slurm")
def test_rehearsal_submitit_local(rehearsal_data: dict[str, Any], tmp_path: Path) -> None:
    """One row through Hydra's submitit launcher in its local mode (-m, a pickled job)."""
    row = "megadepth_dfe"
    sweep = tmp_path / "sweep"
    _train(row, rehearsal_data, sweep, ["trainer=cpu"],
           launcher=["hydra/launcher=slurm_local", f"hydra.sweep.dir={sweep}"])
    job = sweep / "0"
    assert (job / "checkpoints" / "last.ckpt").is_file()
    assert list((sweep / ".submitit").glob("*/*_result.pkl"))
    result = _eval(row, rehearsal_data, tmp_path / "eval", job / "checkpoints" / "last.ckpt")
    assert result["n_pairs"] == rehearsal_data["pairs"]["test"]


def _photometric_error(item: dict[str, Any], x0: torch.Tensor, x1: torch.Tensor) -> float:
    """Mean |I1(x1) - I0(x0)| at ground-truth matches (grey levels in [0, 1])."""
    def sample(image: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
        h, w = image.shape[-2:]
        grid = torch.stack([2 * xy[:, 0] / (w - 1) - 1, 2 * xy[:, 1] / (h - 1) - 1], -1)
        return torch.nn.functional.grid_sample(image[None].float(), grid[None, None].float(),
                                               align_corners=True).ravel()
    return float((sample(item["image1"], x1) - sample(item["image0"], x0)).abs().mean())


@pytest.mark.slow
def test_rehearsal_data_geometry_is_consistent(rehearsal_data: dict[str, Any]) -> None:
    """Through the real loaders: depth, K and pose warp image 0 onto image 1."""
    md, sn = rehearsal_data["megadepth"], rehearsal_data["scannet"]
    sets = [MegaDepthDataset.from_list(
                md["train_root"], f"{md['train_index']}/scene_info_0.1_0.7",
                f"{md['train_index']}/trainvaltest_list/train_list.txt", image_size=160,
                load_depth=True),
            ScanNetDataset.from_list(
                sn["train_root"], f"{sn['train_index']}/scene_data/train",
                f"{sn['train_index']}/scene_data/train_list/scannet_all.txt",
                f"{sn['train_index']}/intrinsics.npz", image_size=(120, 160))]
    for ds in sets:
        assert len(ds) == rehearsal_data["pairs"]["train"]
        for item in ds:
            x0, x1 = gt_matches(item, num=256, depth_tol=0.05)
            assert len(x0) > 64, item["pair_id"]
            assert _photometric_error(item, x0, x1) < 0.08, item["pair_id"]
            # a wrong pose (the inverse) does not explain the depth
            wrong = dict(item, T_0to1=item["T_1to0"])
            assert len(gt_matches(wrong, num=256, depth_tol=0.05)[0]) < len(x0) / 2


def test_missing_loftr_weights_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="LoFTR weights not found: .*outdoor_ds.ckpt"):
        LoFTRMatcher("outdoor", weights=tmp_path / "outdoor_ds.ckpt")


@pytest.mark.slow
def test_depth_of_the_wrong_shape_names_the_file(rehearsal_data: dict[str, Any],
                                                 tmp_path: Path) -> None:
    md, sn = rehearsal_data["megadepth"], rehearsal_data["scannet"]
    root = tmp_path / "md"
    shutil.copytree(md["train_root"], root)
    depth = next(root.rglob("*.h5"))
    with h5py.File(depth, "w") as f:  # transposed
        f.create_dataset("depth", data=np.ones(rehearsal_data["render_hw"][::-1], np.float32))
    ds = MegaDepthDataset.from_list(
        root, f"{md['train_index']}/scene_info_0.1_0.7",
        f"{md['train_index']}/trainvaltest_list/train_list.txt", image_size=160,
        load_depth=True)
    with pytest.raises(ValueError, match=f"{depth.name}: depth is 160x120, its image is 120x160"):
        [ds[i] for i in range(len(ds))]
    root = tmp_path / "sn"
    shutil.copytree(sn["train_root"], root)
    depth = next(root.rglob("depth/*.png"))
    cv2.imwrite(str(depth), np.ones(rehearsal_data["render_hw"][::-1], np.uint16))
    ds = ScanNetDataset.from_list(
        root, f"{sn['train_index']}/scene_data/train",
        f"{sn['train_index']}/scene_data/train_list/scannet_all.txt",
        f"{sn['train_index']}/intrinsics.npz", image_size=(120, 160))
    with pytest.raises(ValueError, match=f"{depth.name}: depth is 160x120"):
        [ds[i] for i in range(len(ds))]


class _NotWeights:
    """A Python object: a pickle holding it is not a weights-only file."""


def _error_case(case: str, data: dict[str, Any], tmp: Path) -> tuple[list[str], str]:
    """The command of one user error and the text its one-line message must hold."""
    md, sn = data["megadepth"], data["scannet"]
    train = ["train.py", "experiment=megadepth_ihls", f"data.index={md['train_index']}",
             f"loftr_weights={data['loftr']['outdoor']}", "trainer=cpu", *TRAIN_SIZE["megadepth"],
             *TWO_STEPS, f"hydra.run.dir={tmp / 'run'}"]
    if case == "wrong_root":
        return [*train, f"data.root={tmp / 'no_such_root'}"], "no_such_root"
    if case in ("missing_image", "depth_shape"):
        root = tmp / "root"
        shutil.copytree(md["train_root"], root)
        if case == "missing_image":
            image = next(root.rglob("*.jpg"))
            image.unlink()
            return [*train, f"data.root={root}"], f"image not found: {image}"
        depth = next(root.rglob("*.h5"))
        with h5py.File(depth, "w") as f:
            f.create_dataset("depth", data=np.ones(data["render_hw"][::-1], np.float32))
        return [*train, f"data.root={root}"], f"{depth}: depth is"
    weights = tmp / "indoor_ds.ckpt"
    if case == "other_dataset":  # the outdoor (MegaDepth) checkpoint for a ScanNet row
        weights = Path(data["loftr"]["outdoor"])
    if case == "not_weights_only":
        torch.save({"state_dict": {}, "extra": _NotWeights()}, weights)
    evaluate = ["eval.py", "experiment=scannet_ransac", f"data.root={sn['test_root']}",
                f"data.index={sn['test_index']}", TEST_SIZE["scannet"], "progress=false",
                f"hydra.run.dir={tmp / 'eval'}", f"loftr_weights={weights}"]
    if case == "not_weights_only":
        return evaluate, "not a weights-only file"
    if case == "other_dataset":
        return evaluate, "named for the outdoor model but config is 'indoor'"
    if case == "missing_weights":
        return evaluate, f"LoFTR weights not found: {weights}"
    raise AssertionError(case)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["wrong_root", "missing_image", "depth_shape",
                                  "missing_weights", "not_weights_only", "other_dataset"])
def test_rehearsal_user_error_is_one_line(case: str, rehearsal_data: dict[str, Any],
                                          tmp_path: Path) -> None:
    args, expected = _error_case(case, rehearsal_data, tmp_path)
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0")
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=600)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{args[0]}: ") and expected in last, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
