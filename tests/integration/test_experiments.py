"""conf/experiment: every paper row and CPU twin composes and instantiates, in train.py's
and eval.py's config; the rows carry the paper's settings; a smoke sweep over the twins."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict
from optional_extras import needs_extra

import twoview  # noqa: F401  (registers the resolvers the configs use)
from twoview.estimators import requires_checkpoint

ROOT = Path(__file__).resolve().parents[2]
CONF = ROOT / "conf"
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
ROWS = ("ransac", "magsac", "dfe", "gradransac", "ihls", "ihls_e2e")
# the CPU twin of each paper row; the ihls twin is the default job (python train.py)
TWINS = {"ransac": "synthetic_ransac", "magsac": "synthetic_magsac", "dfe": "synthetic_dfe",
         "gradransac": "synthetic_gradransac", "ihls": None, "ihls_e2e": "rendered_end2end"}
NEEDS_DATA = ("megadepth_", "scannet_")
NEEDS_CACHE = ("rendered_lg_", "rendered_sift_hard_", "rendered_disk_hard_")
"""Experiments on a built match cache: composed here on the tiny stub cache."""


def _cache_overrides(experiment: str, request: pytest.FixtureRequest) -> list[str]:
    if not experiment.startswith(NEEDS_CACHE):
        return []
    return [f"data.match_cache_dir={request.getfixturevalue('stub_match_cache')}"]


def _compose(name: str, overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=name, overrides=overrides, return_hydra_config=True)
    with open_dict(cfg):
        cfg.paths.output_dir = "/tmp/twoview-test"
        cfg.paths.root_dir = str(ROOT)
    return cfg


def test_every_paper_row_and_twin_exists() -> None:
    for dataset in ("megadepth", "scannet"):
        for row in ROWS:
            assert f"{dataset}_{row}" in EXPERIMENTS
    for twin in TWINS.values():
        assert twin is None or twin in EXPERIMENTS
    for stage in ("matcher", "head", "end2end"):
        assert f"rendered_{stage}" in EXPERIMENTS


def _job(experiment: str | None) -> dict:
    cfg = _compose("train", [] if experiment is None else [f"experiment={experiment}"])
    with open_dict(cfg):
        cfg.pop("hydra")
    return OmegaConf.to_container(cfg, resolve=False)


def test_no_experiment_is_another_under_a_second_name() -> None:
    """No alias: every experiment, and the default job, is a job of its own."""
    jobs = {name: _job(name) for name in [None, *EXPERIMENTS]}
    names = list(jobs)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert jobs[a] != jobs[b], f"experiment {a} and {b} are the same job"


def test_the_ihls_twin_is_the_default_job() -> None:
    cfg = _compose("train", [])
    choices = cfg.hydra.runtime.choices
    assert choices.experiment is None and choices.model == "ihls_head"
    assert choices.data == "synthetic" and choices.trainer == "cpu"
    assert "learned" in cfg.final_eval.estimators


@pytest.mark.parametrize("dataset", ["megadepth", "scannet"])
def test_dataset_rows_share_their_base(dataset: str) -> None:
    """Every megadepth_*/scannet_* file builds on base/<dataset>: a row states what differs."""
    bases = {f"base/{dataset}", f"base/{dataset}_train"}
    base = _leaves(OmegaConf.merge(*(OmegaConf.load(CONF / "experiment" / f"{b}.yaml")
                                     for b in sorted(bases))))
    for name in (e for e in EXPERIMENTS if e.startswith(f"{dataset}_")):
        row = OmegaConf.load(CONF / "experiment" / f"{name}.yaml")
        assert row.defaults[0] in bases, f"{name}: its defaults do not start with a base"
        same = {k for k, v in _leaves(row).items() if k in base and base[k] == v}
        assert not same, f"{name} restates its base: {sorted(same)}"


def _leaves(cfg) -> dict:
    """Dotted key -> value of every leaf outside the defaults list (interpolations as text)."""
    def walk(node, prefix):
        if isinstance(node, dict):
            for k, v in node.items():
                yield from walk(v, f"{prefix}{k}.")
        else:
            yield prefix[:-1], node
    body = OmegaConf.to_container(cfg, resolve=False)
    body.pop("defaults", None)
    return dict(walk(body, ""))


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_instantiates_for_train(experiment: str,
                                           request: pytest.FixtureRequest) -> None:
    cfg = _compose("train", [f"experiment={experiment}", *_cache_overrides(experiment, request)])
    if not cfg.trainable:
        est = instantiate(cfg.estimator)
        assert est.name == cfg.estimator.name
        return
    module = instantiate(cfg.module)
    assert module.hparams.lr == cfg.module.lr
    if not experiment.startswith(NEEDS_DATA):
        datamodule = instantiate(cfg.data)
        assert datamodule.hparams.batch_size == cfg.data.batch_size


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_composes_for_eval(experiment: str, request: pytest.FixtureRequest) -> None:
    paths = ["data.root=/data/root", "data.index=/data/index"]
    cfg = _compose("eval", [f"experiment={experiment}", "ckpt=/some/run.ckpt",
                            *(paths if experiment.startswith(NEEDS_DATA) else []),
                            *_cache_overrides(experiment, request)])
    bench = OmegaConf.to_container(cfg.benchmark, resolve=True)
    assert bench["name"]
    # the run record saves the whole resolved config: every interpolation must resolve
    with open_dict(cfg):
        cfg.pop("hydra")
    OmegaConf.to_container(cfg, resolve=True)
    if not requires_checkpoint(cfg.estimator.name):
        assert instantiate(cfg.estimator).name == cfg.estimator.name


@pytest.mark.parametrize("dataset", ["megadepth", "scannet"])
def test_paper_rows_carry_the_paper_settings(dataset: str) -> None:
    bench = {"megadepth": "megadepth1500", "scannet": "scannet1500"}[dataset]
    head_epochs, head_total = {"megadepth": (48, 16), "scannet": (64, 32)}[dataset]
    e2e_total = {"megadepth": 8, "scannet": 16}[dataset]
    magsac = _compose("train", [f"experiment={dataset}_magsac"])
    assert magsac.estimator.threshold_px == 5.0 and magsac.benchmark.name == bench
    ransac = _compose("train", [f"experiment={dataset}_ransac"])
    assert ransac.estimator.threshold_px == 0.5 and ransac.estimator.prob == 0.99999
    for row in ("ihls", "dfe", "gradransac"):
        cfg = _compose("train", [f"experiment={dataset}_{row}"])
        assert cfg.module.freeze_matcher is True and cfg.module.lr == 1e-4
        assert cfg.trainer.max_epochs == head_epochs
        assert cfg.data.batch_size * cfg.trainer.devices == head_total
        assert cfg.loss.lambda_rot == 10.0 and cfg.loss.lambda_epi == 1e-3
    e2e = _compose("train", [f"experiment={dataset}_ihls_e2e"])
    assert e2e.module.freeze_matcher is False and e2e.module.lr == 1e-5
    assert e2e.module.lambda_match == 1.0 and e2e.trainer.max_epochs == 16
    assert e2e.data.batch_size * e2e.trainer.devices == e2e_total
    assert e2e.trainer.strategy == "ddp" and e2e.trainer.sync_batchnorm is True
    indoor = dataset == "scannet"
    assert e2e.matcher.config == ("indoor" if indoor else "outdoor")
    assert e2e.matcher.border_removal == (0 if indoor else 2)


def test_e2e_eval_takes_the_matcher_from_the_checkpoint() -> None:
    cfg = _compose("eval", ["experiment=megadepth_ihls_e2e", "ckpt=/runs/e2e.ckpt",
                            "loftr_weights=/w/outdoor.ckpt"])
    assert cfg.matcher.weights == "/runs/e2e.ckpt"
    cfg = _compose("train", ["experiment=megadepth_ihls_e2e", "loftr_weights=/w/outdoor.ckpt"])
    assert cfg.matcher.weights == "/w/outdoor.ckpt"


def test_lr_scaling_rule() -> None:
    from twoview.runner import apply_batch_scaling, total_batch_size

    cfg = OmegaConf.create({"data": {"batch_size": 2},
                            "lr_scaling": {"enabled": True, "base_batch": 64}})
    trainer = SimpleNamespace(world_size=8, accumulate_grad_batches=2)
    module = SimpleNamespace(hparams={"lr": 6e-3})
    module.hparams = OmegaConf.create(module.hparams)
    assert total_batch_size(cfg, trainer) == 32
    apply_batch_scaling(cfg, trainer, module)
    assert module.hparams.lr == pytest.approx(6e-3 * 32 / 64)
    cfg.lr_scaling.enabled = False
    apply_batch_scaling(cfg, trainer, module)
    assert module.hparams.lr == pytest.approx(3e-3)


@needs_extra("slurm")
def test_slurm_launcher_composes() -> None:
    cfg = _compose("train", ["hydra/launcher=slurm", "experiment=megadepth_ihls"])
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert launcher.gpus_per_node == 8 and launcher.tasks_per_node == 8
    assert launcher.gpus_per_node == cfg.trainer.devices


def test_local_launcher_composes() -> None:
    cfg = _compose("train", ["hydra/launcher=local"])
    assert cfg.hydra.launcher._target_.endswith("BasicLauncher")


def _run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, WANDB_MODE="offline", HYDRA_FULL_ERROR="0")
    return subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=timeout)


@pytest.mark.slow  # a subprocess or training run of more than 10 s
def test_smoke_sweep_over_the_cpu_twins(tmp_path: Path) -> None:
    twins = sorted(t for t in TWINS.values() if t is not None)
    proc = _run("-m", f"experiment={','.join(twins)}", "++trainer.fast_dev_run=true",
                "data.val.num_pairs=2", f"hydra.sweep.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-4000:]
    jobs = sorted(p for p in tmp_path.iterdir() if p.is_dir() and p.name.isdigit())
    assert len(jobs) == len(twins)
    for job in jobs:
        assert (job / "run_record.json").exists()


def test_missing_dataset_root_is_one_clear_line(tmp_path: Path) -> None:
    proc = _run("experiment=megadepth_ihls", f"hydra.run.dir={tmp_path}", timeout=120)
    assert proc.returncode != 0
    assert "data.root" in proc.stderr and "Traceback" not in proc.stderr
