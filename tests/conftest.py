"""Suite-wide settings: one torch thread (tiny ops; 2-core CI shared with subprocesses)."""

import os
from collections.abc import Callable
from pathlib import Path

import lightning as L
import pytest
import torch

os.environ.setdefault("WANDB_MODE", "offline")
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def save_checkpoint() -> Callable[[L.LightningModule, Path], Path]:
    """``save_checkpoint(module, path)`` writes ``module`` as Lightning's checkpoint file, as
    training would (hyper-parameters and state dict), and returns ``path``."""

    def save(module: L.LightningModule, path: Path) -> Path:
        trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)
        trainer.strategy.connect(module)
        trainer.save_checkpoint(path)
        return path

    return save


class StubMatcher:
    """A matcher stand-in for match-cache tests: depth-exact matches of a rendered pair plus
    shifted outliers (the first ``n_out``), random tau. Knows each pair of ``dataset`` by
    its image bytes."""

    schema = ("stub.confidence", "stub.a", "stub.b", "stub.c")

    def __init__(self, dataset, num: int = 24, n_out: int = 8) -> None:
        import hashlib

        self._key = lambda image: hashlib.sha1(image.numpy().tobytes()).hexdigest()
        self.items = {self._key(dataset[i]["image0"]): dataset[i] for i in range(len(dataset))}
        self.num, self.n_out, self.calls = num, n_out, 0
        self.tau_schema = self.schema

    def __call__(self, image0, image1, mask0=None, mask1=None):
        from twoview.data.depth_matches import gt_matches
        from twoview.models.matchers import Matches

        self.calls += 1
        item = self.items[self._key(image0)]
        x0, x1 = gt_matches(item, num=20 * self.num, seed=1)
        assert len(x0) >= self.num, "rendered pair too small for the stub's matches"
        x0, x1 = x0[: self.num], x1[: self.num].clone()
        x1[: self.n_out] += torch.tensor([25.0, -18.0])
        tau = torch.rand(len(x0), 4, generator=torch.Generator().manual_seed(self.calls))
        return Matches(x0, x1, torch.zeros(len(x0), dtype=torch.int64), tau, batch_size=1,
                       tau_schema=self.schema)


@pytest.fixture(scope="session")
def stub_matcher() -> type[StubMatcher]:
    """The :class:`StubMatcher` class."""
    return StubMatcher


@pytest.fixture(scope="session")
def stub_match_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny match cache (train 4, val 2, test 2 pairs of 60x80 rendered rooms, stub
    matches) in ``<dir>/{train,val,test}``: what ``data.match_cache_dir`` points at."""
    from twoview.data import RenderedTwoView
    from twoview.data.match_cache_build import build_match_cache

    root = tmp_path_factory.mktemp("match_cache")
    for split, n in (("train", 4), ("val", 2), ("test", 2)):
        ds = RenderedTwoView(split, num_pairs=n, image_size=(60, 80), rotation_deg=(5.0, 30.0))
        build_match_cache(root / split, ds, StubMatcher(ds), {"matcher": "stub", "split": split},
                          shard_size=2, num_gt=64, progress=False)
    return root
