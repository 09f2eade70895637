"""IHLS benchmark: implicit vs unrolled backward, throughput vs MAGSAC++, machine limit.

Prints three tables and writes JSON (default benchmarks/results/ihls.json). Not a test:
run it on a quiet machine, e.g.

    python benchmarks/ihls.py                 # the issue's sizes
    python benchmarks/ihls.py --quick         # small sizes, a smoke run
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from memory import peak_bytes

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.geometry import design_matrix, normalize_points, sampson_distance
from twoview.ops import ihls, ihls_solve, ihls_solve_epipolar, robust_weights


def timed(fn, repeats: int, device: torch.device) -> float:
    """Median wall time of fn() in seconds."""
    samples = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        samples.append(time.perf_counter() - start)
    return float(np.median(samples))


def timed_call(fn, samples: list[float], device: torch.device):
    """Call fn(), append its wall time in seconds to samples, return its output."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    out = fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    samples.append(time.perf_counter() - start)
    return out


def synthetic_batch(n_pairs: int, n_matches: int, split: str, seed: int) -> dict:
    ds = SyntheticTwoView(split, seed=seed, num_pairs=n_pairs,
                          num_matches=(n_matches, n_matches), max_matches=n_matches)
    return collate_pairs([ds[i] for i in range(n_pairs)])


def normalised_design(batch: dict, device: torch.device) -> tuple[torch.Tensor, ...]:
    """(B, N, 9) float64 Hartley-normalised design matrix and the two transforms."""
    mask = batch["mask"].to(device).double()
    x0n, T0 = normalize_points(batch["x0"].to(device).double(), mask)
    x1n, T1 = normalize_points(batch["x1"].to(device).double(), mask)
    return design_matrix(x0n, x1n) * mask[..., None], T0, T1


def denormalise(f: torch.Tensor, T0: torch.Tensor, T1: torch.Tensor) -> torch.Tensor:
    return T1.mT @ f.view(-1, 3, 3).to(T0.dtype) @ T0


def backward_case(A: torch.Tensor, cotangent: torch.Tensor, mode: str, iters: int,
                  repeats: int, device: torch.device) -> dict:
    leaf = A.clone().requires_grad_(True)

    def forward():
        return ihls(leaf, 0.5, 1e-6, max_iters=iters, tol=0.0, backward=mode)

    def step():
        (forward() * cotangent).sum().backward()
        leaf.grad = None

    step()  # warm-up
    fwd, bwd = [], []
    for _ in range(repeats):
        loss = (timed_call(forward, fwd, device) * cotangent).sum()
        timed_call(loss.backward, bwd, device)
        leaf.grad = None
    mem = peak_bytes(step, device, inputs=(leaf,))
    return {"mode": mode, "iters": iters, "forward_ms": 1e3 * float(np.median(fwd)),
            "backward_ms": 1e3 * float(np.median(bwd)), "peak_mib": mem / 2**20}


def bench_backward(args, device) -> list[dict]:
    batch = synthetic_batch(args.batch, args.n, "synthetic_easy", seed=1)
    A, _, _ = normalised_design(batch, device)
    cotangent = torch.randn(args.batch, 9, dtype=torch.float64, device=device)
    return [backward_case(A, cotangent, mode, iters, args.repeats, device)
            for mode in ("implicit", "unrolled") for iters in args.iters]


def magsac_fundamental(x0: np.ndarray, x1: np.ndarray) -> np.ndarray | None:
    F, _ = cv2.findFundamentalMat(x0, x1, cv2.USAC_MAGSAC, 1.0, 0.999, 10000)
    return None if F is None or F.shape != (3, 3) else F


def median_inlier_sampson(batch: dict, F: torch.Tensor, ok: np.ndarray) -> float:
    dist = sampson_distance(batch["x0"].double(), batch["x1"].double(), F.cpu().double())
    per_pair = [float(dist[b][batch["is_inlier"][b]].median()) if ok[b] else float("inf")
                for b in range(F.shape[0])]
    return float(np.median(per_pair))


def plain_limit(A: torch.Tensor, eps: float, f0: torch.Tensor | None = None) -> torch.Tensor:
    """Plain IHLS run to convergence (tol 1e-12), from the LSQ start or from f0: (B, 9)."""
    return ihls_solve(A, 0.5, eps, f0, max_iters=5000, tol=1e-12).f


def other_minimum(A: torch.Tensor, eps: float, f: torch.Tensor, ref: torch.Tensor) -> int:
    """Pairs whose f (normalised frame) leads plain IHLS to another minimum than ``ref``,
    the plain limit from the LSQ start; a stopping error at tol 1e-8 does not count."""
    f_lim = plain_limit(A, eps, f.to(A.dtype))
    dist = torch.minimum((f_lim - ref).norm(dim=-1), (f_lim + ref).norm(dim=-1))
    return int((dist > 1e-6).sum())


def bench_throughput(args, device) -> list[dict]:
    batch = synthetic_batch(args.pairs, args.n, args.throughput_split, seed=2)
    x0, x1 = batch["x0"].numpy().astype(np.float64), batch["x1"].numpy().astype(np.float64)
    A_ref = normalised_design(batch, device)[0]
    ref = plain_limit(A_ref, args.eps)
    rows = []

    F_cv = np.zeros((args.pairs, 3, 3))
    ok_cv = np.zeros(args.pairs, dtype=bool)
    start = time.perf_counter()
    for b in range(args.pairs):
        F = magsac_fundamental(x0[b], x1[b])
        if F is not None:
            F_cv[b], ok_cv[b] = F, True
    elapsed = time.perf_counter() - start
    rows.append({"method": "MAGSAC++ (cv2, per pair)", "pairs_per_s": args.pairs / elapsed,
                 "ms_per_pair": 1e3 * elapsed / args.pairs, "mean_iters": float("nan"),
                 "max_iters": "", "pairs_over_60_iters": "", "converged": float("nan"),
                 "median_inlier_sampson_px": median_inlier_sampson(batch, torch.from_numpy(F_cv),
                                                                   ok_cv),
                 "pairs_at_other_minimum": ""})

    # name: (eps schedule, accelerate); every solve uses max_iters=100, tol=1e-8 (the
    # public default tol) on the relative KKT residual; the timing includes the Hartley
    # normalisation and the design matrix
    schedules = {"IHLS (batched, LSQ start)": ((args.eps,), False),
                 "IHLS (batched, LSQ start, accelerate=True)": ((args.eps,), True),
                 "IHLS (batched, LSQ start, accelerate='newton')": ((args.eps,), "newton"),
                 "IHLS (batched, eps continuation)": ((1e-2, 1e-3, 1e-4, 1e-5, args.eps), False)}
    for name, (schedule, accelerate) in schedules.items():
        result = {}

        def solve(schedule=schedule, accelerate=accelerate, result=result):
            A, T0, T1 = normalised_design(batch, device)
            f, iters = None, 0
            for eps in schedule:
                res = ihls_solve(A, 0.5, eps, f, max_iters=100, tol=1e-8,
                                 accelerate=accelerate)
                f, iters = res.f, iters + res.iterations
            result.update(F=denormalise(f, T0, T1), res=res, iters=iters)

        rows.append(_solve_row(name, solve, result, batch, args, device, A_ref, ref))

    # the Kronecker-structured fast path: same problem and stopping rule; the timing
    # includes the Hartley normalisation and the per-point tables (built inside the solve)
    for name, accelerate in (("IHLS epipolar fast path (LSQ start)", False),
                             ("IHLS epipolar fast path (LSQ start, accelerate=True)", True)):
        result = {}

        def solve_fast(accelerate=accelerate, result=result):
            mask = batch["mask"].to(device).double()
            x0n, T0 = normalize_points(batch["x0"].to(device).double(), mask)
            x1n, T1 = normalize_points(batch["x1"].to(device).double(), mask)
            res = ihls_solve_epipolar(x0n, x1n, mask, 0.5, args.eps, max_iters=100, tol=1e-8,
                                      accelerate=accelerate)
            result.update(F=denormalise(res.f, T0, T1), res=res, iters=res.iterations)

        rows.append(_solve_row(name, solve_fast, result, batch, args, device, A_ref, ref))
    return rows


def _solve_row(name: str, solve, result: dict, batch: dict, args, device,
               A_ref: torch.Tensor, ref: torch.Tensor) -> dict:
    elapsed = timed(solve, args.repeats, device)
    ok = result["res"].converged.cpu().numpy()
    iters = result["iters"].double()
    return {"method": name, "pairs_per_s": args.pairs / elapsed,
            "ms_per_pair": 1e3 * elapsed / args.pairs, "mean_iters": float(iters.mean()),
            "max_iters": int(iters.max()), "pairs_over_60_iters": int((iters > 60).sum()),
            "converged": float(ok.mean()),
            "median_inlier_sampson_px": median_inlier_sampson(batch, result["F"],
                                                              np.ones_like(ok)),
            "pairs_at_other_minimum": other_minimum(A_ref, args.eps, result["res"].f, ref)}


def bench_machine_limit(args, device) -> dict:
    batch = synthetic_batch(args.batch, args.n, "synthetic_easy", seed=3)
    A, _, _ = normalised_design(batch, device)
    iters = 50
    per_iter = timed(lambda: ihls_solve(A, 0.5, 1e-6, max_iters=iters, tol=0.0),
                     args.repeats, device) / (iters + 1)  # + the least-squares start
    # accelerate=True: each step also evaluates the Anderson candidate (same Gram form)
    per_iter_acc = timed(lambda: ihls_solve(A, 0.5, 1e-6, max_iters=iters, tol=0.0,
                                            accelerate=True),
                         args.repeats, device) / (iters + 1)
    # accelerate="newton" with tol=0: pairs keep trying Newton steps once converged, so
    # this is about the per-step cost of its Newton phase, not of a typical solve
    per_iter_newton = timed(lambda: ihls_solve(A, 0.5, 1e-6, max_iters=iters, tol=0.0,
                                               accelerate="newton"),
                            args.repeats, device) / (iters + 1)
    p = torch.full((args.batch,), 0.5, dtype=torch.float64, device=device)
    eps = torch.full((args.batch,), 1e-6, dtype=torch.float64, device=device)
    f = torch.linalg.eigh(A.mT @ A)[1][..., 0]
    weights = robust_weights(torch.einsum("bnd,bd->bn", A, f), p, eps)

    def floor():
        torch.linalg.eigh((A * weights[..., None]).mT @ A)

    floor_s = timed(floor, max(args.repeats, 20), device)
    # the epipolar fast path on the same pairs (normalised points, unit weights): per step
    # from the difference of 50 and 0 steps, so its fixed setup is left out
    mask = batch["mask"].to(device).double()
    x0n, _ = normalize_points(batch["x0"].to(device).double(), mask)
    x1n, _ = normalize_points(batch["x1"].to(device).double(), mask)

    def fast(k, accelerate=False):
        return lambda: ihls_solve_epipolar(x0n, x1n, mask, 0.5, 1e-6, max_iters=k, tol=0.0,
                                           accelerate=accelerate)

    fast_setup = timed(fast(0), args.repeats, device)
    fast_iter = (timed(fast(iters), args.repeats, device) - fast_setup) / iters
    fast_iter_acc = (timed(fast(iters, True), args.repeats, device) - fast_setup) / iters
    return {"ihls_ms_per_iter": 1e3 * per_iter, "ihls_accel_ms_per_iter": 1e3 * per_iter_acc,
            "ihls_newton_ms_per_iter": 1e3 * per_iter_newton,
            "gram_plus_eigh_ms": 1e3 * floor_s, "ratio": per_iter / floor_s,
            "ratio_accel": per_iter_acc / floor_s, "ratio_newton": per_iter_newton / floor_s,
            "fast_ms_per_iter": 1e3 * fast_iter, "fast_accel_ms_per_iter": 1e3 * fast_iter_acc,
            "fast_setup_ms": 1e3 * fast_setup, "fast_ratio": fast_iter / floor_s}


def print_table(title: str, rows: list[dict]) -> None:
    print(f"\n## {title}")
    keys = list(rows[0])
    cells = [[f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys]
             for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    print(" | ".join(k.ljust(w) for k, w in zip(keys, widths)))
    print("-|-".join("-" * w for w in widths))
    for c in cells:
        print(" | ".join(v.ljust(w) for v, w in zip(c, widths)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--n", type=int, default=2048)
    parser.add_argument("--iters", type=int, nargs="+", default=[10, 100, 500])
    parser.add_argument("--pairs", type=int, default=64)
    parser.add_argument("--eps", type=float, default=1e-6)
    parser.add_argument("--throughput-split", default="synthetic_easy")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true", help="small sizes for a smoke run")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/ihls.json"))
    args = parser.parse_args()
    if args.quick:
        args.batch, args.n, args.iters, args.pairs, args.repeats = 4, 256, [5, 20], 8, 1
    device = torch.device(args.device)
    cv2.setNumThreads(1)

    backward = bench_backward(args, device)
    print_table(f"Implicit vs unrolled: B={args.batch}, N={args.n}", backward)
    mem = {(r["mode"], r["iters"]): r["peak_mib"] for r in backward}
    lo, hi, mid = min(args.iters), max(args.iters), sorted(args.iters)[len(args.iters) // 2]
    goals = {"implicit_memory_flat": mem["implicit", hi] / mem["implicit", lo],
             "unrolled_over_implicit_memory": mem["unrolled", mid] / mem["implicit", mid]}

    throughput = bench_throughput(args, device)
    print_table(f"Throughput: {args.pairs} pairs of {args.throughput_split}, N={args.n}",
                throughput)
    by_name = {r["method"]: r for r in throughput}
    magsac = by_name["MAGSAC++ (cv2, per pair)"]
    # goal key prefix -> throughput row compared with MAGSAC++ (speed, and accuracy where
    # the key is in with_sampson)
    versus_magsac = {"ihls": "IHLS (batched, LSQ start)",
                     "ihls_accel": "IHLS (batched, LSQ start, accelerate=True)",
                     "ihls_newton": "IHLS (batched, LSQ start, accelerate='newton')",
                     "ihls_fast_accel": "IHLS epipolar fast path (LSQ start, accelerate=True)"}
    with_sampson = ("ihls_accel", "ihls_newton", "ihls_fast_accel")
    for key, method in versus_magsac.items():
        row = by_name[method]
        goals[f"{key}_speedup_vs_magsac"] = row["pairs_per_s"] / magsac["pairs_per_s"]
        if key in with_sampson:
            goals[f"{key}_sampson_over_magsac"] = (row["median_inlier_sampson_px"]
                                                   / magsac["median_inlier_sampson_px"])
    goals["ihls_newton_other_minimum"] = by_name[versus_magsac["ihls_newton"]][
        "pairs_at_other_minimum"]

    limit = bench_machine_limit(args, device)
    print_table(f"Machine limit: B={args.batch}, N={args.n}", [limit])
    goals["per_iter_over_gram_eigh"] = limit["ratio"]
    goals["per_iter_accel_over_gram_eigh"] = limit["ratio_accel"]
    goals["per_iter_newton_over_gram_eigh"] = limit["ratio_newton"]
    goals["fast_per_iter_over_gram_eigh"] = limit["fast_ratio"]

    labels = {
        "implicit_memory_flat": "implicit peak K=max / K=min (goal <= 1.1)",
        "unrolled_over_implicit_memory": f"unrolled / implicit peak at K={mid} (goal >= 20)",
        "ihls_speedup_vs_magsac": "IHLS (LSQ start) pairs/s / MAGSAC++ (goal >= 10)",
        "ihls_accel_speedup_vs_magsac":
            "IHLS (LSQ start, accelerate) pairs/s / MAGSAC++ (goal >= 10)",
        "ihls_accel_sampson_over_magsac":
            "IHLS (accelerate) / MAGSAC++ median inlier Sampson (goal <= 1.05)",
        "ihls_newton_speedup_vs_magsac": "IHLS (LSQ start, newton) pairs/s / MAGSAC++ (goal >= 10)",
        "ihls_newton_sampson_over_magsac":
            "IHLS (newton) / MAGSAC++ median inlier Sampson (goal <= 1.05)",
        "ihls_newton_other_minimum":
            "IHLS (newton) pairs at another minimum than plain IHLS (goal 0)",
        "ihls_fast_accel_speedup_vs_magsac":
            "IHLS epipolar fast path (accelerate) pairs/s / MAGSAC++ (goal >= 10)",
        "ihls_fast_accel_sampson_over_magsac":
            "IHLS epipolar fast path (accelerate) / MAGSAC++ median inlier Sampson (goal <= 1.05)",
        "per_iter_over_gram_eigh": "IHLS per iteration / (gram + eigh) (goal <= 2)",
        "per_iter_accel_over_gram_eigh":
            "IHLS accelerate per iteration / (gram + eigh) (goal <= 2)",
        "per_iter_newton_over_gram_eigh":
            "IHLS newton per iteration, tol=0 / (gram + eigh) (report)",
        "fast_per_iter_over_gram_eigh":
            "IHLS epipolar fast path per iteration / dense (gram + eigh) (report)",
    }
    print_table("Goals", [{"metric": label, "value": goals[key]} for key, label in labels.items()])
    report = {"device": str(device), "torch": torch.__version__, "cv2": cv2.__version__,
              "platform": platform.platform(), "threads": torch.get_num_threads(),
              "args": {k: str(v) for k, v in vars(args).items()},
              "backward": backward, "throughput": throughput, "machine_limit": limit,
              "goals": goals}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
