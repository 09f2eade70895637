"""One training step of the geometry head: time and peak memory, implicit vs unrolled.

    python benchmarks/train_step.py                       # the default job's B, N and M
    python benchmarks/train_step.py --cases "ihls implicit" --repeats 9
    python benchmarks/train_step.py --device cuda         # on a GPU
    python benchmarks/train_step.py --quick               # small smoke run

B, the match counts and M default to the default job's (``python train.py``: conf/data and
conf/model group defaults), read from the composed config.

Prints a table and writes JSON (default benchmarks/results/train_step.json). Not a test.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from ihls import print_table, resolve_device, timed_call, write_json
from memory import peak_bytes

from twoview.data import SyntheticTwoView, collate_pairs

CONF = Path(__file__).resolve().parents[1] / "conf"


# (label, overrides): the IHLS head with either backward, and DFE (BPTT through 5 steps)
CASES = {
    "ihls implicit": ["solver.backward=implicit"],
    "ihls unrolled": ["solver.backward=unrolled"],
    "dfe (bptt)": ["model=dfe"],
}


def compose_train(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def build_module(overrides: list[str]):
    return instantiate(compose_train(overrides).module)


def default_job_batch(args) -> dict:
    """A training batch of the default job's data: B pairs of its match-count range, padded
    to its max_matches (or the --n / --batch overrides)."""
    data = compose_train([]).data
    lo, hi = (args.n, args.n) if args.n else tuple(data.train.num_matches)
    n_max = args.n or data.train.max_matches
    ds = SyntheticTwoView("train", seed=4, num_pairs=args.batch, num_matches=(lo, hi),
                          max_matches=n_max)
    return collate_pairs([ds[i] for i in range(args.batch)])


def step_case(args, label: str, batch: dict, device: torch.device) -> dict:
    torch.manual_seed(0)
    overrides = [*CASES[label], f"solver.max_iters={args.max_iters}"]
    if not label.startswith("dfe"):
        overrides.append(f"model.iterations={args.iterations}")
    module = build_module(overrides).to(device).train()
    optimizer = torch.optim.Adam(module.parameters(), lr=1e-4)
    batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
    info = {}

    def step():
        out = module(batch)
        loss, _ = module.loss(out["F"], batch, valid=out["converged"], weights=out["weights"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        info["iters"] = float(out["iterations"].double().mean())
        info["converged"] = float(out["converged"].double().mean())

    step()  # warm-up
    times: list[float] = []
    for _ in range(args.repeats):
        timed_call(step, times, device)
    mem = peak_bytes(step, device)
    return {"backward": label, "step_ms": 1e3 * float(np.median(times)),
            "peak_mib": mem / 2**20, "mean_solver_iters": info["iters"],
            "frac_converged": info["converged"]}


def main() -> None:
    job = compose_train([])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=job.data.batch_size)
    parser.add_argument("--n", type=int, default=None,
                        help="matches per pair (default: the default job's range, padded)")
    parser.add_argument("--iterations", type=int, default=job.model.iterations,
                        help="M refinement steps")
    parser.add_argument("--max-iters", type=int, default=job.solver.max_iters,
                        help="IHLS iterations cap")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train_step.json"))
    args = parser.parse_args()
    device = resolve_device(args.device, "train_step.py")
    if args.quick:
        args.batch, args.n, args.repeats = 4, 256, 1
    batch = default_job_batch(args)
    rows = [step_case(args, label, batch, device) for label in args.cases]
    n = batch["x0"].shape[1]
    print_table(f"Train step: B={args.batch}, N={n} (padded; valid "
                f"{int(batch['mask'].sum(-1).min())}-{int(batch['mask'].sum(-1).max())}), "
                f"M={args.iterations}, max_iters={args.max_iters}", rows)
    report = {"device": str(device), "torch": torch.__version__,
              "platform": platform.platform(), "threads": torch.get_num_threads(),
              "args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}
    write_json(args.out, report)


if __name__ == "__main__":
    main()
