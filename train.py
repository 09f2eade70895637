"""Train a twoview model: python train.py [experiment=NAME] [key=value ...]"""

import hydra
from omegaconf import DictConfig

from twoview.errors import one_line_errors
from twoview.runner import train


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    with one_line_errors("train.py"):
        return train(cfg)


if __name__ == "__main__":
    main()
