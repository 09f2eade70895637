#!/usr/bin/env bash
# The GPU check of issue 17 in one go; every figure lands in ONE JSON file.
#
#   bash scripts/gpu_check.sh [OUT.json]            # on a CUDA machine (default OUT:
#                                                   # ${OUT:-benchmarks/results}/gpu_check.json)
#   bash scripts/gpu_check.sh --dry-run [OUT.json]  # CPU, --quick sizes, a 1-batch train.py:
#                                                   # the same steps and JSON (the suite runs it)
#
# Steps: benchmarks/ihls.py --device cuda at B = 64, 256 and 1024 pairs (the MAGSAC++ row is
# OpenCV on the CPU, the reference of the goal "IHLS on the GPU >= 10x MAGSAC++ CPU pairs/s at
# B = 1024"; the machine-limit table times Gram + eigh in float64 and float32, the cost of the
# float64 solver), benchmarks/train_step.py --device cuda, and python train.py trainer=gpu for
# one epoch (final_eval off unless GPU_CHECK_FINAL_EVAL=1). Logs go next to the JSON.
set -euo pipefail

DRY_RUN=0
if [[ "${1:-}" == "--dry-run" ]]; then
    DRY_RUN=1
    shift
fi
JSON="$(realpath -m "${1:-${OUT:-benchmarks/results}/gpu_check.json}")"
WORK="$(dirname "$JSON")/gpu_check_parts"
mkdir -p "$WORK"
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" WANDB_MODE="${WANDB_MODE:-offline}"

if [[ $DRY_RUN == 1 ]]; then
    DEVICE=cpu
    QUICK=(--quick)
    TRAIN=(trainer=cpu +trainer.limit_train_batches=1 +trainer.limit_val_batches=1)
else
    DEVICE=cuda
    QUICK=()
    TRAIN=(trainer=gpu)
fi
FINAL_EVAL=false
[[ "${GPU_CHECK_FINAL_EVAL:-0}" == 1 ]] && FINAL_EVAL=true

for B in 64 256 1024; do
    echo "== ihls.py --device $DEVICE --pairs $B"
    python benchmarks/ihls.py --device "$DEVICE" --pairs "$B" "${QUICK[@]}" \
        --out "$WORK/ihls_B$B.json" > "$WORK/ihls_B$B.log" 2>&1
done
echo "== train_step.py --device $DEVICE"
python benchmarks/train_step.py --device "$DEVICE" "${QUICK[@]}" \
    --out "$WORK/train_step.json" > "$WORK/train_step.log" 2>&1
echo "== train.py ${TRAIN[*]} trainer.max_epochs=1"
start=$(date +%s.%N)
python train.py "${TRAIN[@]}" trainer.max_epochs=1 final_eval.enabled=$FINAL_EVAL \
    "hydra.run.dir=$WORK/train_run" > "$WORK/train.log" 2>&1
end=$(date +%s.%N)

python - "$JSON" "$WORK" "$DEVICE" "$DRY_RUN" "$start" "$end" <<'EOF'
import csv
import json
import sys
from pathlib import Path

import torch

out, work, device, dry_run, start, end = sys.argv[1:]
work = Path(work)
ihls = {}
for b in (64, 256, 1024):
    report = json.loads((work / f"ihls_B{b}.json").read_text())
    rows = {r["method"]: r for r in report["throughput"]}
    magsac = rows["MAGSAC++ (cv2, per pair)"]["pairs_per_s"]
    ihls[str(b)] = {
        "pairs": int(report["args"]["pairs"]),
        "magsac_cpu_pairs_per_s": magsac,
        "pairs_per_s": {name: r["pairs_per_s"] for name, r in rows.items()},
        "speedup_vs_magsac_cpu": {name: r["pairs_per_s"] / magsac for name, r in rows.items()
                                  if not name.startswith("MAGSAC")},
        "machine_limit": report["machine_limit"],
        "backward": report["backward"],
    }
best_1024 = max(ihls["1024"]["speedup_vs_magsac_cpu"].values())
metrics = {}
for path in sorted((work / "train_run").rglob("metrics.csv")):
    for row in csv.DictReader(path.open()):
        metrics.update({k: float(v) for k, v in row.items() if v not in ("", None)})
report = {
    "device": device,
    "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    "torch": torch.__version__,
    "dry_run": dry_run == "1",
    "ihls": ihls,
    "goal_ihls_10x_magsac_cpu_at_1024": {"best_speedup": best_1024, "met": best_1024 >= 10},
    "train_step": json.loads((work / "train_step.json").read_text())["rows"],
    "train_one_epoch": {"wall_s": float(end) - float(start), "last_logged": metrics},
}
Path(out).write_text(json.dumps(report, indent=2))
print(f"wrote {out}")
EOF
