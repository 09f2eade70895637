"""Train a twoview model: python train.py [experiment=NAME] [key=value ...]"""

import sys

import hydra
from omegaconf import DictConfig
from omegaconf.errors import InterpolationToMissingValueError, MissingMandatoryValue

from twoview.runner import UsageError, train


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    try:
        return train(cfg)
    except UsageError as err:
        sys.exit(f"train.py: {err}")
    except (MissingMandatoryValue, InterpolationToMissingValueError) as err:
        reason = str(err).splitlines()[0]
        sys.exit(f"train.py: a required setting is missing ({reason}); set it on the "
                 "command line, e.g. data.root=PATH data.index=PATH (see data/README.md)")


if __name__ == "__main__":
    main()
