"""The pinned ALIKED / DISK / LightGlue weights: every key accounted for, bad files refused."""

from __future__ import annotations

import shutil
import socket
from pathlib import Path

import kornia.feature as KF
import pytest
import torch

from twoview.models.matchers import pretrained
from twoview.models.matchers.lightglue import (
    DERIVED_KEYS,
    LightGlueMatcher,
    lightglue_state_dict,
)
from twoview.models.matchers.pretrained import INSTALL, WEIGHTS, load_weights, weights_dir

try:
    weights_dir()
    HAVE_WEIGHTS = all((weights_dir() / name).is_file() for name in WEIGHTS)
except FileNotFoundError:
    HAVE_WEIGHTS = False
needs_weights = pytest.mark.skipif(not HAVE_WEIGHTS, reason=f"weights missing: {INSTALL}")


@needs_weights
def test_pinned_files_match_their_sha256() -> None:
    for name, digest in WEIGHTS.items():
        assert pretrained.sha256_file(weights_dir() / name) == digest


@needs_weights
@pytest.mark.parametrize(("name", "build", "inner"), [
    ("aliked-n16.pth", lambda: KF.ALIKED("aliked-n16"), None),
    ("disk-depth-save.pth", KF.DISK, "extractor"),
])
def test_detector_weights_load_strictly(name: str, build, inner: str | None) -> None:
    raw = load_weights(name)
    if inner is not None:
        assert set(raw) == {inner}  # nothing else in the file
        raw = raw[inner]
    model = build()
    assert set(model.state_dict()) == set(raw)
    model.load_state_dict(raw, strict=True)
    for key, value in model.state_dict().items():
        assert torch.equal(value, raw[key]), key


@needs_weights
@pytest.mark.parametrize("features", ["aliked", "disk"])
def test_lightglue_keys_all_accounted_for(features: str) -> None:
    file_keys = set(load_weights(f"{features}_lightglue.pth"))
    state, unused = lightglue_state_dict(features)
    model = KF.LightGlue(features=None, input_dim=128)
    model_keys = set(model.state_dict())
    # each file key is loaded (possibly renamed) or listed as unused; nothing else
    assert len(state) + len(unused) == len(file_keys)
    assert set(state) <= model_keys
    assert model_keys - set(state) == DERIVED_KEYS
    if features == "aliked":
        assert unused == [] and set(state) == file_keys
    else:
        assert unused == sorted(f"log_assignment.{i}.r" for i in range(9))
        renamed = {}
        for k in file_keys:
            kind, layer, rest = (k.split(".", 2) + ["", ""])[:3]
            if kind in ("self_attn", "cross_attn"):
                renamed[k] = f"transformers.{layer}.{kind}.{rest}"
        assert {v.split(".")[1] for v in renamed.values()} == {str(i) for i in range(9)}
        loaded = {renamed.get(k, k) for k in file_keys} - set(unused)
        assert loaded == set(state)
    derived = model.confidence_thresholds.clone()
    model.load_state_dict(state, strict=False)
    for key, value in model.state_dict().items():
        if key in DERIVED_KEYS:
            assert torch.equal(value, derived)  # rebuilt by the constructor, not loaded
        else:
            assert torch.equal(value, state[key]), key


@needs_weights
def test_corrupted_file_is_refused(tmp_path: Path) -> None:
    name = "aliked-n16.pth"
    target = tmp_path / name
    shutil.copyfile(weights_dir() / name, target)
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256") as err:
        load_weights(name, directory=tmp_path)
    assert INSTALL in str(err.value) and "\n" not in str(err.value)


def test_missing_file_and_package_are_refused(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(FileNotFoundError, match="missing") as err:
        load_weights("disk_lightglue.pth", directory=tmp_path)
    assert INSTALL in str(err.value) and "\n" not in str(err.value)
    monkeypatch.setattr(pretrained, "PACKAGE", "twoview_no_such_package")
    with pytest.raises(FileNotFoundError, match="not installed") as err:
        load_weights("disk_lightglue.pth")
    assert INSTALL in str(err.value)
    with pytest.raises(KeyError, match="unknown file"):
        load_weights("superpoint.pth")


def test_package_is_located_not_imported() -> None:
    import sys

    if HAVE_WEIGHTS:
        weights_dir()
    assert pretrained.PACKAGE not in sys.modules


@needs_weights
def test_no_socket_during_load_or_inference(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("a socket was opened")

    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    for features in ("aliked", "disk"):
        m = LightGlueMatcher(features, max_keypoints=64)
        img = torch.rand(1, 1, 64, 96)
        out = m(img, img)
        assert out.tau.shape[1] == 4 and not m.training
        assert not any(p.requires_grad and p.grad is not None for p in m.parameters())
