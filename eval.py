"""Evaluate an estimator: python eval.py benchmark=NAME estimator=NAME [ckpt=PATH]"""

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from twoview.errors import one_line_errors
from twoview.runner import evaluate_benchmark

CONF = Path(__file__).resolve().parent / "conf"


def _check_choices(argv: list[str]) -> None:
    """One clear line for an unknown estimator or benchmark (before Hydra's own error)."""
    for arg in argv:
        group, _, choice = arg.partition("=")
        if group in ("estimator", "benchmark") and choice:
            options = sorted(p.stem for p in (CONF / group).glob("*.yaml"))
            if choice not in options:
                sys.exit(f"eval.py: unknown {group} '{choice}'; choose from {', '.join(options)}")


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    with one_line_errors("eval.py"):
        evaluate_benchmark(cfg)


if __name__ == "__main__":
    _check_choices(sys.argv[1:])
    main()
