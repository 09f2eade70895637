"""twoview: learned, outlier-robust two-view geometry (fundamental / essential matrices).

Layers, one-way: ``ops`` (pure tensor math) <- ``geometry`` <- ``models`` <- ``lit``.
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
