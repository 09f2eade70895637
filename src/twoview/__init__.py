"""twoview: learned, outlier-robust two-view geometry (fundamental / essential matrices).

Layers, one-way (``tests/test_layers.py`` checks them): errors <- ops <- geometry <- metrics <-
data <- losses <- models <- estimators <- evaluation <- report <- lit <- runner <- demo.
"""

import json
import os
from pathlib import Path

from omegaconf import ListConfig, OmegaConf

__version__ = "0.1.0"


def wandb_offline() -> bool:
    """W&B runs offline unless the user set WANDB_MODE, or an API key without a mode."""
    mode = os.environ.get("WANDB_MODE")
    if mode:
        return mode in ("offline", "dryrun", "disabled")
    return not os.environ.get("WANDB_API_KEY")


# used by conf/logger/wandb.yaml as ${twoview_wandb_offline:}
if not OmegaConf.has_resolver("twoview_wandb_offline"):
    OmegaConf.register_new_resolver("twoview_wandb_offline", wandb_offline)


def first_not_null(*values: object) -> object:
    """The first argument that is not None (None when all are)."""
    return next((v for v in values if v is not None), None)


def repeat(item: str, count: int) -> list[str]:
    """``[item] * count``: ``${twoview_repeat:ihls,${model.iterations}}`` is the paper's
    schedule, M IHLS steps, for the learned estimator."""
    return [str(item)] * int(count)


if not OmegaConf.has_resolver("twoview_repeat"):
    OmegaConf.register_new_resolver("twoview_repeat", repeat)


# ${twoview_first:${ckpt},${loftr_weights}}: e.g. the end-to-end checkpoint at eval, the
# stage-1 matcher weights at training
if not OmegaConf.has_resolver("twoview_first"):
    OmegaConf.register_new_resolver("twoview_first", first_not_null)


def match_cache_tau_schema(folder: str) -> ListConfig:
    """The tau schema recorded in the manifest of the match cache in ``folder``.

    Raises:
        FileNotFoundError: one line naming the folder and the builder command.
    """
    path = Path(str(folder)).expanduser() / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"no match cache at {path.parent} (no manifest.json); build it with: python "
            "scripts/build_match_cache.py matcher=aliked_lightglue data=rendered_photo "
            "split=<train|val|test> num_pairs=N, or point data.match_cache_dir at one")
    # a ListConfig, not a list: Hydra's instantiate re-wraps resolved values as config nodes
    return OmegaConf.create(list(json.loads(path.read_text())["tau_schema"]))


# ${twoview_cache_tau_schema:${data.match_cache_dir}/train}: a head reads the tau of the
# matcher that built its training cache (conf/experiment/rendered_lg_*.yaml)
if not OmegaConf.has_resolver("twoview_cache_tau_schema"):
    OmegaConf.register_new_resolver("twoview_cache_tau_schema", match_cache_tau_schema)
