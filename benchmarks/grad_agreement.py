"""Gradient agreement of the IHLS backwards on one fixed batch: implicit against unrolled.

    python benchmarks/grad_agreement.py                         # the default job's head at init
    python benchmarks/grad_agreement.py --ckpt RUN/checkpoints/best.ckpt   # trained weights
    python benchmarks/grad_agreement.py --quick                 # small smoke run

Each variant is a point of the ablation's backward line (conf/ablation: ``default`` =
implicit, ``backward_unrolled``, ``backward_unrolled_truncated``) on top of the default job
(or of ``--overrides``), with the same weights and the same batch; its gradient of the
head's training loss is compared with the implicit one: cosine, relative error
||g - g_ref|| / ||g_ref||, norm ratio ||g|| / ||g_ref||, and the cosine of g_init's and
g_ref's parameters alone. Two solver settings: ``job`` (the composed config's tol and
max_iters) and ``converged`` (tol 1e-12, max_iters 1000: the backwards should agree there).

Prints a table and writes JSON (default benchmarks/results/grad_agreement.json), which
``python -m twoview.report`` renders as grad_agreement.md when it lies under the report's
directory. Not a test.
"""

from __future__ import annotations

import argparse
import platform
import shlex
import sys
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from ihls import print_table, resolve_device, write_json

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.lit.ablation import compare_backwards
from twoview.report.ablations import GRAD_AGREEMENT_KIND

CONF = Path(__file__).resolve().parents[1] / "conf"
VARIANTS = ("default", "backward_unrolled", "backward_unrolled_truncated")
"""The conf/ablation points compared; the first is the reference."""
SETTINGS = {"job": [], "converged": ["solver.tol=1e-12", "solver.max_iters=1000"]}
"""Solver settings on top of each variant."""


def compose_variant(overrides: list[str], variant: str, settings: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train",
                       overrides=[*overrides, f"+ablation={variant}", *SETTINGS[settings]])


def fixed_batch(data, size: int, n: int | None, seed: int) -> dict:
    """``size`` training pairs of the composed data config (or ``n`` matches each)."""
    lo, hi = (n, n) if n else tuple(data.train.num_matches)
    ds = SyntheticTwoView("train", seed=seed, num_pairs=size, num_matches=(lo, hi),
                          max_matches=n or data.train.max_matches)
    return collate_pairs([ds[i] for i in range(size)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--overrides", nargs="*", default=[],
                        help="Hydra overrides of the job, e.g. model.iterations=3")
    parser.add_argument("--ckpt", type=Path, default=None,
                        help="a GeometryHeadModule checkpoint of that job (default: init)")
    parser.add_argument("--batch", type=int, default=None, help="default: the job's")
    parser.add_argument("--n", type=int, default=None,
                        help="matches per pair (default: the job's range, padded)")
    parser.add_argument("--seed", type=int, default=0, help="weights and forward seed")
    parser.add_argument("--data-seed", type=int, default=0)
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path,
                        default=Path("benchmarks/results/grad_agreement.json"))
    args = parser.parse_args()
    device = resolve_device(args.device, "grad_agreement.py")
    job = compose_variant(args.overrides, VARIANTS[0], "job")
    size = args.batch or job.data.batch_size
    if args.quick:
        size, args.n = 2, args.n or 64
    batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v
             for k, v in fixed_batch(job.data, size, args.n, args.data_seed).items()}
    state = None
    if args.ckpt is not None:
        state = torch.load(args.ckpt, map_location="cpu", weights_only=True)["state_dict"]
    rows = []
    for settings in args.settings:
        modules = {}
        for variant in VARIANTS:
            torch.manual_seed(args.seed)
            module = instantiate(compose_variant(args.overrides, variant, settings).module)
            if state is None:
                state = module.state_dict()
            module.load_state_dict(state)
            modules[variant] = module.to(device).train()
        for row in compare_backwards(modules, batch, VARIANTS[0], seed=args.seed):
            rows.append({"variant": row.pop("variant"), "settings": settings, **row})
    n = batch["x0"].shape[1]
    weights = f"checkpoint {args.ckpt}" if args.ckpt else f"init (seed {args.seed})"
    print_table(f"Gradient agreement with {VARIANTS[0]} (implicit): B={size}, N={n}, "
                f"M={job.model.iterations}, weights {weights}", rows)
    report = {"kind": GRAD_AGREEMENT_KIND, "reference": VARIANTS[0],
              "note": f"B={size}, N={n}, M={job.model.iterations}, weights {weights}",
              "command": shlex.join(["python", "benchmarks/grad_agreement.py", *sys.argv[1:]]),
              "settings": {k: v for k, v in SETTINGS.items() if k in args.settings},
              "device": str(device), "torch": torch.__version__,
              "platform": platform.platform(),
              "threads": torch.get_num_threads(), "variants": rows}
    write_json(args.out, report)


if __name__ == "__main__":
    main()
