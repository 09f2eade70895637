"""What train.py and eval.py run: Hydra config in, fitted model / results out."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from twoview import wandb_offline
from twoview.errors import UsageError, first_line, usage_error_of
from twoview.estimators import Estimator, requires_checkpoint
from twoview.evaluation import evaluate, evaluate_interleaved, format_table

log = logging.getLogger("twoview")


def _instantiate_group(cfg: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict-of-configs group (loggers, callbacks)."""
    if not cfg:
        return []
    return [instantiate(c) for c in cfg.values() if isinstance(c, DictConfig) and "_target_" in c]


def _finish_wandb() -> None:
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:
        wandb.finish()


def run_record(cfg: DictConfig) -> dict[str, Any]:
    """Git commit, seed and a hash of the data configuration, saved next to every result."""
    repo = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                                text=True, timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=repo,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, None
    data_cfg = cfg.get("data") if cfg.get("data") is not None else cfg.get("benchmark")
    data_json = json.dumps(OmegaConf.to_container(data_cfg, resolve=True) if data_cfg else None,
                           sort_keys=True, default=str)
    return {"git_commit": commit, "git_dirty": dirty, "seed": cfg.get("seed"),
            "data_hash": hashlib.sha256(data_json.encode()).hexdigest()[:16],
            "task": cfg.get("task_name"), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "host": platform.node()}


def _save_run_record(cfg: DictConfig, out: Path) -> None:
    OmegaConf.save(cfg, out / "config_resolved.yaml", resolve=True)
    (out / "run_record.json").write_text(json.dumps(run_record(cfg), indent=2) + "\n")


def output_dir(cfg: DictConfig) -> Path:
    path = Path(cfg.paths.output_dir)
    path.mkdir(parents=True, exist_ok=True)
    return path


def pin_threads(cfg: DictConfig) -> None:
    """Set torch's intra-op CPU threads to ``cfg.num_threads`` (null: leave torch's default).

    Training results are bit-for-bit reproducible only for a fixed thread count: some CPU
    kernels split their reductions by thread, so 1 and 2 threads give different losses
    from the first step on. torch's default follows ``OMP_NUM_THREADS`` or the core count,
    i.e. the shell and the machine, hence a fixed value in the config. CPU load itself does
    not change the results (OpenMP's dynamic thread adjustment is off by default).

    Raises:
        UsageError: when ``num_threads`` is not a positive integer.
    """
    n = cfg.get("num_threads")
    if n is None:
        return
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise UsageError(f"num_threads must be a positive integer or null, got {n!r}")
    torch.set_num_threads(n)


def train(cfg: DictConfig) -> float | None:
    """Fit the configured module, then (optionally) compare all estimators.

    Returns the value of ``cfg.optimized_metric`` after fit, for sweepers.
    """
    if "WANDB_MODE" not in os.environ and wandb_offline():
        os.environ["WANDB_MODE"] = "offline"
    pin_threads(cfg)
    L.seed_everything(cfg.seed, workers=True)
    out = output_dir(cfg)
    _save_run_record(cfg, out)
    if not cfg.get("trainable", True):
        return evaluate_row(cfg, out)
    try:
        datamodule = instantiate(cfg.data)
        module = instantiate(cfg.module)
        loggers = _instantiate_group(cfg.get("logger")) or False
        callbacks = _instantiate_group(cfg.get("callbacks"))
        trainer: L.Trainer = instantiate(cfg.trainer, logger=loggers, callbacks=callbacks)
        apply_batch_scaling(cfg, trainer, module)
        trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
        metric = trainer.callback_metrics.get(cfg.optimized_metric)
        value = None if metric is None else float(metric)
        if trainer.is_global_zero and cfg.final_eval.enabled and not trainer.fast_dev_run:
            final_evaluation(cfg, _best_checkpoint(trainer), out)
        return value
    finally:
        _finish_wandb()


def total_batch_size(cfg: DictConfig, trainer: L.Trainer) -> int:
    """Pairs per optimizer step over all processes: per-device batch x world x accumulation."""
    per_device = int(cfg.data.get("batch_size", 1))
    return per_device * int(trainer.world_size) * int(trainer.accumulate_grad_batches)


def apply_batch_scaling(cfg: DictConfig, trainer: L.Trainer, module: L.LightningModule) -> None:
    """Report the total batch; with ``lr_scaling.enabled`` set lr = lr * total / base_batch.

    The official implementation scales its learning rate by total batch / 64.
    """
    total = total_batch_size(cfg, trainer)
    scaling = cfg.get("lr_scaling") or {}
    lr = module.hparams.get("lr")
    if scaling.get("enabled") and lr is not None:
        base = int(scaling.get("base_batch", 64))
        module.hparams.lr = float(lr) * total / base
        log.info("total batch %d (%d per device x %d processes); lr scaled %.3g -> %.3g "
                 "(x %d / %d)", total, cfg.data.batch_size, trainer.world_size, lr,
                 module.hparams.lr, total, base)
    else:
        log.info("total batch %d (%d per device x %d processes)", total,
                 cfg.data.get("batch_size", 1), trainer.world_size)


def evaluate_row(cfg: DictConfig, out: Path) -> float:
    """train.py on an experiment with nothing to train: evaluate its estimator instead.

    Runs ``cfg.estimator`` on ``cfg.benchmark`` (``trainer.fast_dev_run``: 2 pairs), writes
    ``final_eval/<benchmark>/<estimator>.json`` and returns AUC@5 (a fraction).
    """
    if cfg.get("benchmark") is None or cfg.get("estimator") is None:
        raise UsageError("trainable=false needs a benchmark and an estimator in the config")
    fast = bool((cfg.get("trainer") or {}).get("fast_dev_run"))
    max_pairs = 2 if fast else cfg.benchmark.get("max_pairs")
    estimator = build_estimator(cfg.estimator)
    log.info("nothing to train in this experiment: evaluating %s on %s", estimator.name,
             cfg.benchmark.name)
    dataset = _benchmark_dataset(cfg.benchmark, max_pairs, progress=cfg.get("progress", True))
    result = evaluate(estimator, dataset, max_pairs=max_pairs, benchmark=cfg.benchmark.name,
                      desc=f"{cfg.benchmark.name}/{estimator.name}",
                      batch_size=int((cfg.get("final_eval") or {}).get("batch_size", 1)))
    result.write_json(out / "final_eval" / cfg.benchmark.name / f"{estimator.name}.json")
    print("\n" + format_table([result]))
    return float(result.auc[5])


def _benchmark_dataset(benchmark: DictConfig, max_pairs: int | None = None,
                       progress: bool = True) -> Any:
    """Instantiate a benchmark's dataset (missing or bad data: a :class:`UsageError`).
    A matched dataset (image benchmarks) matches its first ``max_pairs`` pairs up front,
    with a progress bar, so the matcher runs once however many estimators follow."""
    dataset = _instantiate(benchmark.dataset)
    if hasattr(dataset, "prepare"):
        dataset.prepare(max_pairs, progress=progress)
    return dataset


def _best_checkpoint(trainer: L.Trainer) -> str | None:
    callback = trainer.checkpoint_callback
    if callback is None:
        return None
    for path in (callback.best_model_path, callback.last_model_path):
        if path and Path(path).exists():
            return path
    return None


def config_dir() -> Path:
    """The primary config directory of the running Hydra app (conf/ of the repo)."""
    if HydraConfig.initialized():
        for source in HydraConfig.get().runtime.config_sources:
            if source.provider == "main" and source.schema == "file":
                return Path(source.path)
    return Path(__file__).resolve().parents[2] / "conf"


def _group_cfg(group: str, name: str) -> DictConfig:
    """Load conf/<group>/<name>.yaml; an unknown name is a :class:`UsageError`."""
    path = config_dir() / group / f"{name}.yaml"
    if not path.exists():
        choices = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise UsageError(f"unknown {group} '{name}'; choose from {choices}")
    return OmegaConf.load(path)


def estimator_config(name: str, overrides: Mapping[str, Any] | None = None) -> DictConfig:
    """conf/estimator/<name>.yaml, the settings eval.py uses, with ``overrides`` set (a
    :class:`UsageError` for an unknown name or a key the file lacks);
    :func:`build_estimator` builds it."""
    cfg = _group_cfg("estimator", name)
    for key, value in (overrides or {}).items():
        if key not in cfg:
            raise UsageError(f"conf/estimator/{name}.yaml has no key '{key}'")
        cfg[key] = value
    return cfg


def _benchmark_cfg(name: str, context: DictConfig | None = None) -> DictConfig:
    """Load conf/benchmark/<name>.yaml; ``${data.*}`` and ``${matcher}`` resolve in context.
    The context's own benchmark, with its overrides, when it is the one named."""
    if context is not None and (context.get("benchmark") or {}).get("name") == name:
        return context.benchmark
    root = {"benchmark": _group_cfg("benchmark", name)}
    for key in ("data", "matcher"):
        if context is not None and context.get(key) is not None:
            root[key] = context[key]
    return OmegaConf.create(root).benchmark


def final_evaluation(cfg: DictConfig, ckpt: str | None, out: Path) -> list[Any]:
    """Every estimator of ``cfg.final_eval`` on every benchmark, on the same pairs.

    ``learned`` uses this run's checkpoint unless ``final_eval.checkpoints`` names one.
    """
    checkpoints = with_default_checkpoint(cfg.final_eval.estimators,
                                          dict(cfg.final_eval.get("checkpoints") or {}), ckpt)
    return compare(cfg.final_eval.benchmarks, cfg.final_eval.estimators, checkpoints,
                   cfg.final_eval.max_pairs, out / "final_eval", context=cfg,
                   batch_size=int(cfg.final_eval.get("batch_size", 1)))


def with_default_checkpoint(entries: Any, checkpoints: dict[str, Any],
                            ckpt: str | None) -> dict[str, Any]:
    """``checkpoints`` with ``ckpt`` added for every plain entry (not ``NAME@LABEL``, which
    names its own) whose config is a learned-estimator config (``learned``,
    ``learned_fast``, ...) and that has none of its own, and for every entry of such a
    config whose row is a mapping of knobs without a ``ckpt`` (``learned@paper: {start:
    head}``: the same checkpoint under other knobs)."""
    if ckpt:
        for entry in map(str, entries):
            if _group_cfg("estimator", entry.split("@")[0]).get("name") != "learned":
                continue
            row = checkpoints.get(entry)
            if isinstance(row, Mapping) and "ckpt" not in row:
                checkpoints[entry] = {**row, "ckpt": ckpt}
            elif "@" not in entry:
                checkpoints.setdefault(entry, ckpt)
    return checkpoints


def compare(benchmarks: Any, estimators: Any, checkpoints: dict[str, str],
            max_pairs: int | None, out: Path, context: DictConfig | None = None,
            batch_size: int = 1) -> list[Any]:
    """Run each estimator on each benchmark (the same pairs), write JSONs and a table.

    ``batch_size`` pairs go to each ``estimate_batch`` call (estimators that batch, e.g.
    ``learned``, run them together; the others loop over them one at a time), and every
    estimator runs on one such chunk before the next (:func:`evaluate_interleaved`), so
    their ms/pair share the machine's load.

    Each estimator is built from its config, conf/estimator/<name>.yaml. An entry
    ``NAME@LABEL`` is another row of config NAME (e.g. ``learned@seed1``), reported as
    ``NAME@LABEL``. ``checkpoints[entry]`` is a checkpoint path or a mapping of config
    overrides for that row (``{ckpt: PATH, start: head}``). Rows whose config needs a
    checkpoint (:func:`twoview.estimators.requires_checkpoint`) and get none are skipped
    with a warning.
    """
    configs = {}
    for entry in estimators:
        row = checkpoints.get(entry)
        overrides = row if isinstance(row, Mapping) else {"ckpt": row} if row else {}
        cfg = estimator_config(str(entry).split("@")[0], overrides)
        configs[str(entry)] = (cfg, bool(overrides.get("ckpt")))
    results = []
    progress = context is None or bool(context.get("progress", True))
    for bench_name in benchmarks:
        dataset = _benchmark_dataset(_benchmark_cfg(bench_name, context), max_pairs,
                                     progress=progress)
        rows = []
        for est_name, (est_cfg, has_ckpt) in configs.items():
            if requires_checkpoint(est_cfg.name) and not has_ckpt:
                log.warning("no checkpoint for '%s', skipping it", est_name)
                continue
            rows.append((est_name, build_estimator(est_cfg), batch_size))
        for result in evaluate_interleaved(rows, dataset, chunk=batch_size, max_pairs=max_pairs,
                                           progress=progress, benchmark=bench_name):
            result.write_json(out / bench_name / f"{result.estimator}.json")
            results.append(result)
    print("\n" + format_table(results))
    for result in results:
        for kind, (count, example) in result.failure_kinds().items():
            print(f"{result.benchmark}/{result.estimator}: {count} of {result.n_pairs} "
                  f"pairs failed with {kind}"
                  + (f" (e.g. {example.split(': ', 1)[1]})" if example != kind else ""))
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(format_table(results, markdown=True) + "\n")
    return results


def _instantiate(cfg: DictConfig) -> Any:
    """``instantiate(cfg)``, a usage error in a constructor raised as a plain
    :class:`UsageError` instead of Hydra's wrapped error; any other error as it is."""
    try:
        return instantiate(cfg)
    except Exception as err:
        usage = usage_error_of(err)
        if usage is None or (usage is err and isinstance(err, UsageError)):
            raise
        raise UsageError(first_line(usage)) from err


def build_estimator(cfg: DictConfig) -> Estimator:
    """Instantiate an estimator config (conf/estimator); a missing or unusable checkpoint or
    a rejected setting is a :class:`UsageError`, any other error (a bug) propagates."""
    return _instantiate(cfg)


def evaluate_benchmark(cfg: DictConfig) -> dict[str, Any] | list[Any]:
    """eval.py: one estimator on one benchmark; prints the table, writes results.json.

    With ``compare=[names]`` it runs those estimators on the same pairs of ``benchmark``
    (or of each of ``compare_benchmarks`` when set), in one run (checkpoints from
    ``checkpoints={name: path}``).
    """
    pin_threads(cfg)
    if cfg.get("compare"):
        checkpoints = with_default_checkpoint(cfg.compare, dict(cfg.get("checkpoints") or {}),
                                              cfg.get("ckpt"))
        _save_run_record(cfg, output_dir(cfg))
        benchmarks = cfg.get("compare_benchmarks") or [cfg.benchmark.name]
        return compare(benchmarks, cfg.compare, checkpoints,
                       cfg.benchmark.get("max_pairs"), output_dir(cfg) / "compare", context=cfg,
                       batch_size=int(cfg.get("batch_size", 1)))

    estimator = build_estimator(cfg.estimator)
    dataset = _benchmark_dataset(cfg.benchmark, cfg.benchmark.get("max_pairs"),
                                 progress=cfg.get("progress", True))
    result = evaluate(estimator, dataset, max_pairs=cfg.benchmark.get("max_pairs"),
                      progress=cfg.get("progress", True), benchmark=cfg.benchmark.name,
                      batch_size=int(cfg.get("batch_size", 1)))
    print("\n" + format_table([result]))
    path = output_dir(cfg) / "results.json"
    _save_run_record(cfg, output_dir(cfg))
    result.write_json(path)
    print(f"wrote {path}")
    return result.to_json_dict()
