"""One training step of the geometry head per ablation point: time and peak memory.

    python benchmarks/train_step.py                       # default, backward_unrolled, dfe
    python benchmarks/train_step.py --cases all           # every conf/ablation point, and dfe
    python benchmarks/train_step.py --cases default p_1.0 --repeats 9
    python benchmarks/train_step.py --device cuda         # on a GPU
    python benchmarks/train_step.py --quick               # small smoke run

A case is a point of conf/ablation (``+ablation=<name>`` on the default job: the point's
solver, M and tau) or ``dfe`` (``model=dfe``: backpropagation through its 5 steps). Every
case trains on the same fixed batch of the default job's data (B, the match-count range,
padded to its max_matches; or --batch / --n). The timed steps are interleaved, one step of
each case per round, so that load from other jobs falls on all cases alike and the
``vs_first`` column (step time over the first case's) is a ratio measured in one run.

Prints a table and writes JSON (default benchmarks/results/train_step.json). Not a test.
"""

from __future__ import annotations

import argparse
import platform
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from ihls import print_table, resolve_device, timed_call, write_json
from memory import peak_bytes

from twoview.data import SyntheticTwoView, collate_pairs

CONF = Path(__file__).resolve().parents[1] / "conf"
DEFAULT_CASES = ("default", "backward_unrolled", "dfe")
DFE = "dfe"


def ablation_points() -> list[str]:
    """The point names of conf/ablation, ``default`` first."""
    names = sorted(p.stem for p in (CONF / "ablation").glob("*.yaml"))
    return ["default", *(n for n in names if n != "default")]


def case_overrides(case: str) -> list[str]:
    if case == DFE:
        return ["model=dfe"]
    if case not in ablation_points():
        raise SystemExit(f"train_step.py: unknown case {case!r}: not a conf/ablation point "
                         f"({', '.join(ablation_points())}) nor {DFE!r}")
    return [f"+ablation={case}"]


def compose_train(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def default_job_batch(batch_size: int, n: int | None) -> dict:
    """``batch_size`` training pairs of the default job's data (``n`` matches each if given)."""
    data = compose_train([]).data
    lo, hi = (n, n) if n else tuple(data.train.num_matches)
    ds = SyntheticTwoView("train", seed=4, num_pairs=batch_size, num_matches=(lo, hi),
                          max_matches=n or data.train.max_matches)
    return collate_pairs([ds[i] for i in range(batch_size)])


def make_step(case: str, overrides: list[str], batch: dict, device: torch.device
              ) -> tuple[Callable[[], None], dict]:
    """A closure running one optimizer step of the case's module, and the dict it fills
    with the step's solver statistics."""
    torch.manual_seed(0)
    cfg = compose_train([*case_overrides(case), *overrides])
    module = instantiate(cfg.module).to(device).train()
    optimizer = torch.optim.Adam(module.parameters(), lr=1e-4)
    info: dict = {"case": case, "backward": "bptt" if case == DFE else cfg.solver.backward,
                  "M": int(cfg.model.iterations)}

    def step() -> None:
        out = module(batch)
        loss, _ = module.loss(out["F"], batch, valid=out["converged"], weights=out["weights"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        iters = out["iterations"]
        info["mean_solver_iters"] = float(iters.double().mean()) if iters.numel() else 0.0
        info["frac_converged"] = float(out["converged"].double().mean())

    return step, info


def main() -> None:
    job = compose_train([])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(DEFAULT_CASES),
                        help="conf/ablation points and/or 'dfe'; 'all': every point and dfe")
    parser.add_argument("--overrides", nargs="*", default=[],
                        help="Hydra overrides for every case, e.g. solver.tol=1e-8")
    parser.add_argument("--batch", type=int, default=job.data.batch_size)
    parser.add_argument("--n", type=int, default=None,
                        help="matches per pair (default: the default job's range, padded)")
    parser.add_argument("--repeats", type=int, default=3, help="timed rounds")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train_step.json"))
    args = parser.parse_args()
    device = resolve_device(args.device, "train_step.py")
    cases = [*ablation_points(), DFE] if args.cases == ["all"] else list(dict.fromkeys(args.cases))
    for case in cases:
        case_overrides(case)  # unknown names fail before any work
    if args.quick:
        args.batch, args.n, args.repeats = 4, 256, 1
    batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v
             for k, v in default_job_batch(args.batch, args.n).items()}
    steps = {case: make_step(case, args.overrides, batch, device) for case in cases}
    times: dict[str, list[float]] = {case: [] for case in cases}
    for step, _ in steps.values():
        step()  # warm-up
    for _ in range(args.repeats):
        for case, (step, _) in steps.items():
            timed_call(step, times[case], device)
    rows = []
    for case, (step, info) in steps.items():
        rows.append({**info, "step_ms": 1e3 * float(np.median(times[case])),
                     "peak_mib": peak_bytes(step, device) / 2**20})
    for row in rows:
        row["vs_first"] = row["step_ms"] / rows[0]["step_ms"]
    n = batch["x0"].shape[1]
    print_table(f"Train step: B={args.batch}, N={n} (padded; valid "
                f"{int(batch['mask'].sum(-1).min())}-{int(batch['mask'].sum(-1).max())}), "
                f"{args.repeats} interleaved rounds", rows)
    report = {"device": str(device), "torch": torch.__version__,
              "platform": platform.platform(), "threads": torch.get_num_threads(),
              "args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}
    write_json(args.out, report)


if __name__ == "__main__":
    main()
