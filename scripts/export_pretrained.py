"""Export a trained head as a shipped ``pretrained:<name>`` file (twoview/pretrained).

    python scripts/export_pretrained.py outputs/train/rlg1/checkpoints/best.ckpt \\
        --name aliked_lightglue --matcher aliked_lightglue \\
        --command "python train.py experiment=rendered_lg_ihls seed=1"

Keeps the head's weights (``head.*``) and the module's hyper-parameters, drops the
optimizer and loop state, and adds the metadata that ``twoview-pretrained`` prints: the
training command, the run's commit and seed (from the run's ``run_record.json``), the
checkpoint's monitored validation score and epoch, and ``--note``. Prints the file's
sha256: pin it in ``twoview.estimators.pretrained.PRETRAINED``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from twoview.data.match_cache_build import file_sha256
from twoview.estimators.checkpoints import head_from_checkpoint, read_checkpoint
from twoview.estimators.pretrained import METADATA_KEY

OUT_DIR = Path(__file__).resolve().parents[1] / "src" / "twoview" / "pretrained"


def monitored_score(ckpt: dict) -> tuple[str | None, float | None]:
    for key, state in ckpt.get("callbacks", {}).items():
        if "ModelCheckpoint" in key and state.get("best_model_score") is not None:
            return state.get("monitor"), float(state["best_model_score"])
    return None, None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ckpt", type=Path, help="a GeometryHeadModule checkpoint")
    parser.add_argument("--name", required=True, help="the pretrained:<name> to write")
    parser.add_argument("--matcher", required=True, help="the matcher whose tau the head reads")
    parser.add_argument("--command", required=True, help="the command that trained it")
    parser.add_argument("--note", default="", help="free text kept in the metadata")
    parser.add_argument("--out-dir", type=Path, default=OUT_DIR)
    args = parser.parse_args()
    ckpt = read_checkpoint(args.ckpt)
    head, hparams = head_from_checkpoint(args.ckpt)  # refuses a file that builds no head
    record_path = args.ckpt.resolve().parent.parent / "run_record.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() else {}
    monitor, score = monitored_score(ckpt)
    meta = {"name": args.name, "matcher": args.matcher,
            "tau_schema": list(getattr(head, "tau_schema", ()) or ()),
            "command": args.command, "commit": record.get("git_commit"),
            "commit_dirty": record.get("git_dirty"), "seed": record.get("seed"),
            "epoch": ckpt.get("epoch"), "monitor": monitor,
            "validation_score": score, "note": args.note}
    state = {k: v.clone() for k, v in ckpt["state_dict"].items() if k.startswith("head.")}
    args.out_dir.mkdir(parents=True, exist_ok=True)
    out = args.out_dir / f"{args.name}.ckpt"
    torch.save({"state_dict": state, "hyper_parameters": hparams, METADATA_KEY: meta}, out)
    digest = file_sha256(out)
    print(json.dumps(meta, indent=2))
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB), sha256 {digest}")


if __name__ == "__main__":
    main()
