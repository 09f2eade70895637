"""Every config composes, every _target_ instantiates, and every constructor config mirrors
its constructor's signature."""

from __future__ import annotations

import inspect
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict
from optional_extras import estimator_param, needs_extra

import twoview  # noqa: F401  (registers the resolvers the configs use)
from twoview.estimators import ESTIMATORS, requires_checkpoint

CONF = Path(__file__).resolve().parents[2] / "conf"
# the groups whose options are constructor configs (a _target_ per option, at the top or, for
# benchmark, callbacks and logger, one level down); the groups left out are global overlays
# (experiment, stage, debug, hparams_search), paths and hydra
CONSTRUCTOR_GROUPS = ("benchmark", "callbacks", "data", "estimator", "logger", "loss",
                      "match_loss", "matcher", "model", "model/start", "module", "solver",
                      "trainer")
# options that are deliberately no constructor: eval.py's data paths
NOT_CONSTRUCTORS = {"data/paths"}
HYDRA_KEYS = {"_target_", "_recursive_", "_convert_", "_partial_"}
# where a target's **kwargs go, when it is not a classmethod forwarding them to its class
KWARGS_GO_TO = {"twoview.data.SyntheticTwoView": "twoview.data.synthetic.SyntheticConfig"}


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(name: str, overrides: list[str]):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=name, overrides=overrides, return_hydra_config=True)
    with open_dict(cfg):  # the interpolations Hydra fills in at run time
        cfg.paths.output_dir = "/tmp/twoview-test"
        cfg.paths.root_dir = str(CONF.parent)
    return cfg


def test_every_config_group_has_options() -> None:
    for group in (*CONSTRUCTOR_GROUPS, "experiment"):
        assert _options(group), f"conf/{group} has no options"


@pytest.mark.parametrize("trainer", _options("trainer"))
@pytest.mark.parametrize("logger", _options("logger"))
def test_train_groups_compose(trainer: str, logger: str) -> None:
    cfg = _compose("train", [f"trainer={trainer}", f"logger={logger}"])
    OmegaConf.to_container(cfg.trainer, resolve=True)
    OmegaConf.to_container(cfg.logger, resolve=True)
    assert cfg.trainer._target_ == "lightning.Trainer"


@pytest.mark.parametrize("experiment", _options("experiment"))
def test_experiments_compose(experiment: str, request: pytest.FixtureRequest) -> None:
    # the match-cache experiments read their tau schema from a built cache: the stub one
    cache = ([f"data.match_cache_dir={request.getfixturevalue('stub_match_cache')}"]
             if experiment.startswith(("rendered_lg_", "rendered_sift_hard_",
                                       "rendered_disk_hard_")) else [])
    cfg = _compose("train", [f"experiment={experiment}", *cache])
    assert cfg.hydra.runtime.choices.experiment == experiment
    module = OmegaConf.to_container(cfg.module, resolve=True)
    assert module["_target_"].startswith("twoview.lit.")


def test_default_job_is_the_group_defaults() -> None:
    """python train.py runs no experiment: its settings are those of the group options."""
    cfg = _compose("train", [])
    choices = cfg.hydra.runtime.choices
    assert choices.experiment is None and choices["model/start"] == "guided"
    for group in ("model", "model/start", "solver", "loss", "module", "trainer", "data"):
        node = OmegaConf.select(cfg, group.replace("/", "."))
        option = OmegaConf.load(CONF / group / f"{choices[group]}.yaml")
        for key in option:
            if key == "defaults" or OmegaConf.is_interpolation(option, str(key)):
                continue
            ours = OmegaConf.to_container(option, resolve=False)[key]
            got = node[key]
            got = OmegaConf.to_container(got) if OmegaConf.is_config(got) else got
            assert got == ours, f"{group}={choices[group]}: {key} is {got}, not {ours}"


def test_default_train_config_instantiates() -> None:
    cfg = _compose("train", [])
    module = instantiate(cfg.module)
    datamodule = instantiate(cfg.data)
    assert module.head.iterations == cfg.model.iterations
    assert type(module.head.start).__name__ == "GuidedStart"
    assert module.head.start.num_hypotheses == cfg.model.start.num_hypotheses
    assert datamodule.hparams.batch_size == cfg.data.batch_size
    for name in ("model_checkpoint", "last_checkpoint", "lr_monitor"):
        instantiate(cfg.callbacks[name])


def test_model_start_eight_point_is_the_papers_start() -> None:
    from twoview.models import EightPointStart

    cfg = _compose("train", ["model/start=eight_point"])
    assert cfg.model.start._target_ == "twoview.models.EightPointStart"
    assert isinstance(instantiate(cfg.module).head.start, EightPointStart)


def _registered(option: str) -> str:
    """The registered estimator an estimator config builds (learned_fast: learned)."""
    return OmegaConf.load(CONF / "estimator" / f"{option}.yaml").name


@pytest.mark.parametrize("estimator", [estimator_param(e) for e in _options("estimator")
                                       if not requires_checkpoint(_registered(e))])
@pytest.mark.parametrize("bench", [b for b in _options("benchmark") if b.startswith("synthetic")])
def test_eval_groups_instantiate(estimator: str, bench: str) -> None:
    cfg = _compose("eval", [f"estimator={estimator}", f"benchmark={bench}"])
    est = instantiate(cfg.estimator)
    assert est.name == estimator
    dataset = instantiate(cfg.benchmark.dataset)
    assert len(dataset) == 500


@pytest.mark.parametrize("estimator", [e for e in _options("estimator")
                                       if requires_checkpoint(_registered(e))])
def test_checkpoint_estimators_need_a_checkpoint(estimator: str) -> None:
    cfg = _compose("eval", [f"estimator={estimator}"])
    assert cfg.estimator.ckpt is None
    with pytest.raises(Exception, match="ckpt"):
        instantiate(cfg.estimator)


def test_checkpoint_estimators_are_the_learned_ones() -> None:
    needs = {name for name in ESTIMATORS if requires_checkpoint(name)}
    assert needs == {"learned", "dfe", "gradransac"}
    with pytest.raises(ValueError, match="unknown estimator 'nope'"):
        requires_checkpoint("nope")


@pytest.mark.parametrize("estimator", _options("estimator"))
def test_estimator_configs_name_their_registered_estimator(estimator: str) -> None:
    cfg = OmegaConf.load(CONF / "estimator" / f"{estimator}.yaml")
    # a preset (learned_fast) names the estimator it configures
    assert cfg._target_ == "twoview.estimators.build"
    assert cfg.name == estimator or estimator.startswith(f"{cfg.name}_")
    assert cfg.name in ESTIMATORS
    # a checkpoint estimator's config takes the run's checkpoint, the others have no ckpt
    assert ("ckpt" in cfg) == requires_checkpoint(cfg.name)


# --- configs mirror constructors ------------------------------------------------------------


def _targets(node: Any, where: str) -> Iterator[tuple[str, DictConfig]]:
    """Every (location, config) with a ``_target_`` in ``node``, at any depth (interpolations
    point at other groups, which are checked on their own)."""
    if isinstance(node, DictConfig):
        if "_target_" in node:
            yield where, node
        for key in node:
            if not (OmegaConf.is_interpolation(node, str(key)) or OmegaConf.is_missing(node, key)):
                yield from _targets(node[key], f"{where}.{key}")
    elif isinstance(node, ListConfig):
        for i, item in enumerate(node):
            yield from _targets(item, f"{where}[{i}]")


def _parameters(cfg: DictConfig) -> dict[str, inspect.Parameter]:
    """The named parameters a ``_target_`` config may set.

    ``twoview.estimators.build(name, **overrides)`` forwards to the registered factory
    ``name``. Other ``**kwargs`` go to the class of a classmethod
    (``MegaDepthDataset.from_list``), to the parent class of a class
    (``ExpectedTwoViewLoss`` -> ``TwoViewLoss``), or as :data:`KWARGS_GO_TO` says.
    """
    target = get_object(cfg._target_)
    if cfg._target_ == "twoview.estimators.build":
        target = ESTIMATORS[cfg.name]
    params = dict(inspect.signature(target).parameters)
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        if cfg._target_ in KWARGS_GO_TO:
            receiver = get_object(KWARGS_GO_TO[cfg._target_])
        elif inspect.isclass(target):
            receiver = target.__mro__[1]
        else:
            receiver = getattr(target, "__self__", None)
        assert inspect.isclass(receiver), f"{cfg._target_}: where do its **kwargs go?"
        # allowed, never required: the forwarding target may pass some itself
        params.update({n: p.replace(default=None) for n, p in
                       inspect.signature(receiver).parameters.items() if n not in params})
    return {n: p for n, p in params.items()
            if n != "self" and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}


def _constructor_options() -> list[str]:
    return [f"{group}={name}" for group in CONSTRUCTOR_GROUPS for name in _options(group)]


@pytest.mark.parametrize("option", _constructor_options())
def test_configs_mirror_their_constructors(option: str) -> None:
    """Every key of a ``_target_`` config is a parameter of the target, and every required
    parameter has a key (``name`` of an estimator config picks the registered factory).

    Each option is checked as train.py composes it (its own defaults list included).
    """
    group, name = option.split("=")
    cfg = OmegaConf.select(_compose("train", [option]), group.replace("/", "."))
    found = list(_targets(cfg, group))
    if f"{group}/{name}" in NOT_CONSTRUCTORS:
        assert not found, f"{option}: expected no _target_"
        return
    assert found, f"{option}: no _target_"
    for where, node in found:
        params = _parameters(node)
        keys = {str(k) for k in node} - HYDRA_KEYS
        if node._target_ == "twoview.estimators.build":
            keys -= {"name"}
        assert keys <= set(params), f"{where}: not parameters of {node._target_}: " \
                                    f"{sorted(keys - set(params))}"
        required = {n for n, p in params.items() if p.default is p.empty}
        assert required <= keys, f"{where}: required by {node._target_}: " \
                                 f"{sorted(required - keys)}"


@pytest.mark.parametrize("module", _options("module"))
def test_module_configs_mirror_their_constructors(module: str) -> None:
    """A module config lists every constructor argument (they become the saved hparams)."""
    cfg = OmegaConf.load(CONF / "module" / f"{module}.yaml")
    params = set(inspect.signature(get_object(cfg._target_).__init__).parameters) - {"self"}
    keys = {k for k in cfg if not str(k).startswith("_")}
    assert keys == params, f"config only: {keys - params}; constructor only: {params - keys}"


# --- launchers ------------------------------------------------------------------------------

# what a cluster job asks the scheduler for; the rest (folder, job name, logs) is the same for
# a local and a SLURM submitit run
CLUSTER_SETTINGS = {
    "timeout_min", "cpus_per_task", "gpus_per_node", "tasks_per_node", "mem_gb", "nodes",
    "partition", "qos", "comment", "constraint", "exclude", "gres", "cpus_per_gpu",
    "gpus_per_task", "mem_per_gpu", "mem_per_cpu", "account", "signal_delay_s",
    "max_num_timeout", "additional_parameters", "array_parallelism", "setup",
}
# the job's own settings, which must agree between the two
JOB_SETTINGS = {"name", "submitit_folder", "stderr_to_stdout"}


@needs_extra("slurm")
def test_slurm_and_submitit_local_launchers_differ_only_in_cluster_settings() -> None:
    slurm, local = (OmegaConf.to_container(_compose("train", [f"hydra/launcher={name}"])
                                           .hydra.launcher, resolve=False)
                    for name in ("slurm", "submitit_local"))
    assert slurm["_target_"].endswith("SlurmLauncher")
    assert local["_target_"].endswith("LocalLauncher")
    keys = (set(slurm) | set(local)) - {"_target_"}
    differ = {k for k in keys if slurm.get(k) != local.get(k)}
    assert differ <= CLUSTER_SETTINGS, f"not cluster settings: {sorted(differ - CLUSTER_SETTINGS)}"
    assert keys <= CLUSTER_SETTINGS | JOB_SETTINGS, sorted(keys - CLUSTER_SETTINGS - JOB_SETTINGS)


def test_evaluation_batches_by_default(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """eval.py, compare= and final_eval hand batches of pairs to estimate_batch."""
    from twoview import runner

    assert _compose("eval", [])["batch_size"] > 1
    train = _compose("train", [])
    assert train.final_eval.batch_size > 1
    seen: list[int] = []

    def fake_evaluate(estimator: Any, dataset: Any, **kw: Any) -> Any:
        seen.append(kw["batch_size"])
        raise StopIteration

    def fake_interleaved(rows: Any, dataset: Any, *, chunk: int, **kw: Any) -> Any:
        seen.extend([chunk, *(batch for _, _, batch in rows)])
        raise StopIteration

    monkeypatch.setattr(runner, "evaluate", fake_evaluate)
    monkeypatch.setattr(runner, "evaluate_interleaved", fake_interleaved)
    with pytest.raises(StopIteration):
        runner.compare(["synthetic_easy"], ["magsac_px"], {}, 2, tmp_path, batch_size=7)
    cfg = _compose("eval", ["batch_size=5", "benchmark.max_pairs=2", "estimator=magsac_px"])
    with pytest.raises(StopIteration):
        runner.evaluate_benchmark(cfg)
    assert seen == [7, 7, 5]
