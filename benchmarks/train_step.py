"""One training step of the geometry head: time and peak memory, implicit vs unrolled.

    python benchmarks/train_step.py            # B=16, N=2048, M=2 (the issue's setting)
    python benchmarks/train_step.py --quick    # small smoke run

Prints a table and writes JSON (default benchmarks/results/train_step.json). Not a test.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from ihls import print_table, synthetic_batch, timed_call
from memory import peak_bytes

CONF = Path(__file__).resolve().parents[1] / "conf"


# (label, overrides): the IHLS head with either backward, and DFE (BPTT through 5 steps)
CASES = {
    "ihls implicit": ["solver.backward=implicit"],
    "ihls unrolled": ["solver.backward=unrolled"],
    "dfe (bptt)": ["model=dfe"],
}


def build_module(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    return instantiate(cfg.module)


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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--n", type=int, default=2048)
    parser.add_argument("--iterations", type=int, default=2, help="M refinement steps")
    parser.add_argument("--max-iters", type=int, default=100, help="IHLS iterations cap")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train_step.json"))
    args = parser.parse_args()
    if args.quick:
        args.batch, args.n, args.repeats = 4, 256, 1
    device = torch.device(args.device)
    batch = synthetic_batch(args.batch, args.n, "train", seed=4)
    rows = [step_case(args, label, batch, device) for label in CASES]
    print_table(f"Train step: B={args.batch}, N={args.n}, M={args.iterations}, "
                f"max_iters={args.max_iters}", rows)
    report = {"device": str(device), "torch": torch.__version__,
              "platform": platform.platform(), "threads": torch.get_num_threads(),
              "args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
