"""The one-at-a-time ablation's configs (conf/ablation, hparams_search=ihls_ablation_1d):
every point composes and instantiates, changes exactly its knob, none repeats the default
job, and the sweep runs every point once (the tests never run the sweep)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

import twoview  # noqa: F401  (registers the resolvers the configs use)
from twoview.lit.ablation import RunSummary
from twoview.runner import with_default_checkpoint

CONF = Path(__file__).resolve().parents[2] / "conf"
POINTS = sorted(p.stem for p in (CONF / "ablation").glob("*.yaml"))
OTHERS = [p for p in POINTS if p != "default"]
# what each point sets besides its knob's key (the truncated unroll: the depth too)
ALSO_CHANGED = {"backward_unrolled_truncated": {"solver.unroll_depth"}}
# the default job's value of each knob, written out (conf/solver/ihls.yaml, conf/model)
DEFAULT_JOB = {"solver.p": 0.5, "solver.eps": 1e-6, "solver.max_iters": 100,
               "model.iterations": 2, "solver.backward": "implicit", "model.use_tau": True}
# the values the issue asks for, the default's included
LINES = {"solver.p": {0.25, 0.5, 0.75, 1.0, 1.5}, "solver.eps": {1e-8, 1e-6, 1e-4, 1e-2},
         "solver.max_iters": {5, 20, 100}, "model.iterations": {0, 1, 2, 3, 4},
         "solver.backward": {"implicit", "unrolled", "unrolled@5"},
         "model.use_tau": {True, False}}


def _compose(overrides: list[str], hydra: bool = False):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=overrides, return_hydra_config=hydra)
    with open_dict(cfg):
        cfg.paths.output_dir = "/tmp/twoview-test"
        cfg.paths.root_dir = str(CONF.parent)
    return cfg


def _leaves(node: Any, where: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out = {}
        for key, value in node.items():
            out.update(_leaves(value, f"{where}.{key}" if where else str(key)))
        return out
    return {where: node}


def _unresolved(cfg) -> dict[str, Any]:
    """The leaves as written (interpolations unresolved), the point's label left out."""
    leaves = _leaves(OmegaConf.to_container(cfg, resolve=False))
    return {k: v for k, v in leaves.items() if not k.startswith(("ablation.", "paths."))}


def test_the_options_are_the_issues_points() -> None:
    assert "default" in POINTS and len(POINTS) == 17
    seen: dict[str, set] = {}
    for point in POINTS:
        cfg = _compose([f"+ablation={point}"])
        key = cfg.ablation.key
        for k in (LINES if key is None else [key]):
            seen.setdefault(k, set()).add(cfg.ablation.value if key else DEFAULT_JOB[k])
    assert seen == LINES


@pytest.mark.parametrize("point", POINTS)
def test_point_composes_and_instantiates(point: str) -> None:
    cfg = _compose([f"+ablation={point}"])
    solver = instantiate(cfg.solver)
    model = instantiate(cfg.model)
    module = instantiate(cfg.module)
    callback = instantiate(cfg.callbacks.run_summary)
    assert isinstance(callback, RunSummary) and callback.monitor == cfg.optimized_metric
    head = module.head
    assert head.iterations == model.iterations == cfg.model.iterations
    assert head.use_tau == cfg.model.use_tau
    for s in (solver, head.solver):
        assert float(s.p) == cfg.solver.p and float(s.eps) == pytest.approx(cfg.solver.eps)
        assert s.max_iters == cfg.solver.max_iters and s.backward == cfg.solver.backward
        assert s.unroll_depth == cfg.solver.unroll_depth
    # the label names the knob's value, as the report reads it
    if cfg.ablation.key is not None and point != "backward_unrolled_truncated":
        assert cfg.ablation.value == OmegaConf.select(cfg, cfg.ablation.key)
    # test: the deployed estimator and the paper's pipeline, from this run's checkpoint
    fe = cfg.final_eval
    assert list(fe.estimators) == ["learned", "learned@paper"]
    assert list(fe.benchmarks) == ["synthetic_hard"] and fe.max_pairs is None
    rows = with_default_checkpoint(fe.estimators, dict(fe.checkpoints), "run.ckpt")
    assert rows["learned"] == "run.ckpt"
    paper = dict(rows["learned@paper"])
    assert paper["ckpt"] == "run.ckpt" and paper["start"] == "head"
    assert list(paper["schedule"]) == ["ihls"] * cfg.model.iterations


@pytest.mark.parametrize("point", OTHERS)
def test_point_changes_its_knob_only(point: str) -> None:
    default = _unresolved(_compose(["+ablation=default"]))
    cfg = _compose([f"+ablation={point}"])
    changed = {k for k in default.keys() | _unresolved(cfg).keys()
               if default.get(k) != _unresolved(cfg).get(k)}
    key = cfg.ablation.key
    assert changed == {key} | ALSO_CHANGED.get(point, set())
    assert OmegaConf.select(cfg, key) != DEFAULT_JOB[key]  # never the default under a name


def test_default_point_is_the_default_job() -> None:
    job = _unresolved(_compose([]))
    point = _unresolved(_compose(["+ablation=default"]))
    for key, value in DEFAULT_JOB.items():
        assert job[key] == value
    # the measurement settings only: the final evaluation's rows and the run summary
    assert {k.split(".")[0] for k in job.keys() ^ point.keys()
            | {k for k in job.keys() & point.keys() if job[k] != point[k]}} \
        <= {"final_eval", "callbacks"}


def _jobs(search: str, *extra: str) -> list[list[str]]:
    """The jobs of ``python train.py -m hparams_search=SEARCH EXTRA...``, as the basic
    sweeper splits them (sweep parameters first, then the command line's)."""
    cfg = _compose([f"hparams_search={search}"], hydra=True)
    params = [f"{k}={v}" for k, v in cfg.hydra.sweeper.params.items()]
    parsed = OverridesParser.create().parse_overrides([*params, *extra])
    return BasicSweeper.split_arguments(parsed, None)[0]


def test_sweep_runs_every_point_once() -> None:
    cfg = _compose(["hparams_search=ihls_ablation_1d"], hydra=True)
    assert cfg.hydra.mode == RunMode.MULTIRUN and cfg.optimized_metric == "val/auc@5"
    assert OmegaConf.to_container(cfg.hydra.sweep, resolve=False)["subdir"] == \
        "${hydra:runtime.choices.ablation}_seed${seed}"
    jobs = _jobs("ihls_ablation_1d")
    assert sorted(j[0] for j in jobs) == sorted(f"+ablation={p}" for p in POINTS)
    assert {j[1] for j in jobs} == {"seed=0"}
    seeds = _jobs("ihls_ablation_1d_seeds")
    assert seeds == [["+ablation=default", "seed=1"], ["+ablation=default", "seed=2"]]
    # the seed set and the points are overridable on the command line
    wide = _jobs("ihls_ablation_1d", "seed=0,1,2")
    assert len(wide) == 3 * len(POINTS)
    some = _jobs("ihls_ablation_1d", "+ablation=p_0.25,tau_off")
    assert some == [["+ablation=p_0.25", "seed=0"], ["+ablation=tau_off", "seed=0"]]


def test_swept_points_compose_in_the_sweep() -> None:
    """A job of the sweep: its point's values on top of the sweep config."""
    cfg = _compose(["hparams_search=ihls_ablation_1d", "+ablation=eps_1e-8", "seed=0"],
                   hydra=True)
    assert cfg.solver.eps == pytest.approx(1e-8) and cfg.ablation.knob == "eps"
    assert cfg.hydra.runtime.choices.ablation == "eps_1e-8"
