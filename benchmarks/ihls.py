"""IHLS benchmark: implicit vs unrolled backward, dense vs structured Gram vs MAGSAC++.

The throughput table compares the op on a dense design matrix with the op on
``EpipolarRows`` (the Kronecker-structured Gram, how the model and the estimators call it)
and with MAGSAC++. Prints four tables and writes JSON (default benchmarks/results/ihls.json).
Not a test: run it on a quiet machine, e.g.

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
from twoview.ops import EpipolarRows, ihls, ihls_solve, robust_weights


def resolve_device(name: str, script: str) -> torch.device:
    """The --device argument as a torch.device; a one-line exit when CUDA is asked for and
    absent."""
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"{script}: --device {name}: CUDA is not available on this machine")
    return device


def write_json(out: Path, report: dict) -> None:
    """Write a benchmark's JSON report (parents created) and say where."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {out}")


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

    # name: (rows, eps schedule); every solve uses max_iters=100, tol=1e-8 (the public
    # default tol) on the relative KKT residual; the timing includes the Hartley
    # normalisation and the design matrix (dense) or nothing more (structured: the
    # per-point tables are built inside the solve)
    schedules = {"IHLS dense Gram (LSQ start)": ("dense", (args.eps,)),
                 "IHLS structured Gram (LSQ start)": ("structured", (args.eps,)),
                 "IHLS structured Gram (eps continuation)":
                     ("structured", (1e-2, 1e-3, 1e-4, 1e-5, args.eps))}
    for name, (kind, schedule) in schedules.items():
        result = {}

        def solve(kind=kind, schedule=schedule, result=result):
            design, T0, T1 = problem_rows(batch, device, kind)
            f, iters = None, 0
            for eps in schedule:
                res = ihls_solve(design, 0.5, eps, f, max_iters=100, tol=1e-8)
                f, iters = res.f, iters + res.iterations
            result.update(F=denormalise(f, T0, T1), res=res, iters=iters)

        rows.append(_solve_row(name, solve, result, batch, args, device, A_ref, ref))
    return rows


def problem_rows(batch: dict, device: torch.device, kind: str):
    """The rows of the normalised problem, dense (B, N, 9) or EpipolarRows, and T0, T1."""
    if kind == "dense":
        return normalised_design(batch, device)
    mask = batch["mask"].to(device).double()
    x0n, T0 = normalize_points(batch["x0"].to(device).double(), mask)
    x1n, T1 = normalize_points(batch["x1"].to(device).double(), mask)
    return EpipolarRows(x0n, x1n, mask), T0, T1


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
    iters = 50
    per_iter = {}
    for kind in ("dense", "structured"):
        rows, _, _ = problem_rows(batch, device, kind)
        per_iter[kind] = timed(lambda rows=rows: ihls_solve(rows, 0.5, 1e-6, max_iters=iters,
                                                            tol=0.0),
                               args.repeats, device) / (iters + 1)  # + the LSQ start
    A, _, _ = normalised_design(batch, device)
    p = torch.full((args.batch,), 0.5, dtype=torch.float64, device=device)
    eps = torch.full((args.batch,), 1e-6, dtype=torch.float64, device=device)
    f = torch.linalg.eigh(A.mT @ A)[1][..., 0]
    weights = robust_weights(torch.einsum("bnd,bd->bn", A, f), p, eps)

    def floor():
        torch.linalg.eigh((A * weights[..., None]).mT @ A)

    floor_s = timed(floor, max(args.repeats, 20), device)
    # what float64 costs: the same floor in float32 (the solver itself stays float64)
    A32, weights32 = A.float(), weights.float()
    floor32_s = timed(lambda: torch.linalg.eigh((A32 * weights32[..., None]).mT @ A32),
                      max(args.repeats, 20), device)
    return {"gram_plus_eigh_f32_ms": 1e3 * floor32_s, "f64_over_f32": floor_s / floor32_s,
            "dense_ms_per_iter": 1e3 * per_iter["dense"],
            "structured_ms_per_iter": 1e3 * per_iter["structured"],
            "gram_plus_eigh_ms": 1e3 * floor_s, "ratio": per_iter["dense"] / floor_s,
            "structured_ratio": per_iter["structured"] / floor_s}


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
    device = resolve_device(args.device, "ihls.py")
    if args.quick:
        args.batch, args.n, args.iters, args.pairs, args.repeats = 4, 256, [5, 20], 8, 1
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
    dense = by_name["IHLS dense Gram (LSQ start)"]
    structured = by_name["IHLS structured Gram (LSQ start)"]
    goals["ihls_speedup_vs_magsac"] = dense["pairs_per_s"] / magsac["pairs_per_s"]
    goals["structured_speedup_vs_magsac"] = structured["pairs_per_s"] / magsac["pairs_per_s"]
    goals["structured_over_dense"] = structured["pairs_per_s"] / dense["pairs_per_s"]
    goals["structured_sampson_over_magsac"] = (structured["median_inlier_sampson_px"]
                                               / magsac["median_inlier_sampson_px"])
    goals["structured_other_minimum"] = structured["pairs_at_other_minimum"]

    limit = bench_machine_limit(args, device)
    print_table(f"Machine limit: B={args.batch}, N={args.n}", [limit])
    goals["per_iter_over_gram_eigh"] = limit["ratio"]
    goals["structured_per_iter_over_gram_eigh"] = limit["structured_ratio"]
    goals["f64_over_f32"] = limit["f64_over_f32"]

    labels = {
        "implicit_memory_flat": "implicit peak K=max / K=min (goal <= 1.1)",
        "unrolled_over_implicit_memory": f"unrolled / implicit peak at K={mid} (goal >= 20)",
        "ihls_speedup_vs_magsac": "IHLS dense Gram pairs/s / MAGSAC++ (goal >= 10)",
        "structured_speedup_vs_magsac":
            "IHLS structured Gram pairs/s / MAGSAC++ (goal >= 10)",
        "structured_over_dense": "IHLS structured / dense Gram pairs/s (keep it if > 1)",
        "structured_sampson_over_magsac":
            "IHLS structured / MAGSAC++ median inlier Sampson (goal <= 1.05)",
        "structured_other_minimum":
            "IHLS structured pairs at another minimum than dense IHLS (goal 0)",
        "per_iter_over_gram_eigh": "IHLS dense per iteration / (gram + eigh) (goal <= 2)",
        "structured_per_iter_over_gram_eigh":
            "IHLS structured per iteration / dense (gram + eigh) (report)",
        "f64_over_f32": "(gram + eigh) float64 / float32 time (the float64 cost, report)",
    }
    print_table("Goals", [{"metric": label, "value": goals[key]} for key, label in labels.items()])
    report = {"device": str(device), "torch": torch.__version__, "cv2": cv2.__version__,
              "platform": platform.platform(), "threads": torch.get_num_threads(),
              "args": {k: str(v) for k, v in vars(args).items()},
              "backward": backward, "throughput": throughput, "machine_limit": limit,
              "goals": goals}
    write_json(args.out, report)


if __name__ == "__main__":
    main()
