"""Evaluate an estimator: python eval.py benchmark=NAME estimator=NAME [ckpt=PATH]"""

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig
from omegaconf.errors import InterpolationToMissingValueError, MissingMandatoryValue

from twoview.runner import UsageError, evaluate_benchmark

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
    try:
        evaluate_benchmark(cfg)
    except UsageError as err:
        sys.exit(f"eval.py: {err}")
    except (MissingMandatoryValue, InterpolationToMissingValueError) as err:
        reason = str(err).splitlines()[0]
        sys.exit(f"eval.py: a required setting is missing ({reason}); set it on the "
                 "command line, e.g. data.root=PATH data.index=PATH (see data/README.md)")


if __name__ == "__main__":
    _check_choices(sys.argv[1:])
    main()
