"""twoview: learned, outlier-robust two-view geometry (fundamental / essential matrices).

Layers, one-way (``tests/test_layers.py`` checks them): ops <- geometry <- metrics <- data <-
losses <- models <- estimators <- evaluation <- report <- lit <- runner <- demo.
"""

import os

from omegaconf import OmegaConf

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


# ${twoview_first:${ckpt},${loftr_weights}}: e.g. the end-to-end checkpoint at eval, the
# stage-1 matcher weights at training
if not OmegaConf.has_resolver("twoview_first"):
    OmegaConf.register_new_resolver("twoview_first", first_not_null)
