"""LightningDataModule over image-pair datasets (rendered, MegaDepth, ScanNet) with GT matches."""

from __future__ import annotations

from hydra.utils import instantiate
from omegaconf import DictConfig
from torch.utils.data import Dataset

from twoview.data.supervised import WithGTMatches
from twoview.lit.common import SplitLoaders, plain


class ImagePairDataModule(SplitLoaders):
    """Train / val / test loaders of image-pair datasets given as Hydra configs.

    The datasets are built in :meth:`setup` from their ``_target_`` configs (so the
    checkpointed hyper-parameters stay plain data) and wrapped in
    :class:`twoview.data.supervised.WithGTMatches`. Batches hold ``image0``, ``image1``
    (B, 1, H, W), ``depth*``, ``mask*`` where the dataset has them, ``K0``, ``K1``,
    ``T_0to1``, ``x0_gt``, ``x1_gt`` (B, V, 2) and ``pair_id``. All images of a dataset must
    share one size (rendered: fixed; MegaDepth: padded squares; ScanNet: 640x480).

    Args:
        train, val, test: dataset configs (``_target_`` + kwargs); ``test`` may be None.
        batch_size: pairs per device and step.
        num_workers: DataLoader workers.
        num_gt_matches: V, GT matches per pair for the epipolar loss.
        seed: GT-match sampling seed.
        root, index: the dataset root and index folder that the dataset configs
            interpolate (``${data.root}``); recorded, not used directly.
    """

    def __init__(
        self,
        train: dict | DictConfig,
        val: dict | DictConfig,
        test: dict | DictConfig | None = None,
        batch_size: int = 2,
        num_workers: int = 0,
        num_gt_matches: int = 1024,
        seed: int = 0,
        root: str | None = None,
        index: str | None = None,
    ) -> None:
        super().__init__()
        self.root, self.index = root, index
        self.dataset_cfgs = {"train": plain(train), "val": plain(val), "test": plain(test)}
        self.save_hyperparameters({**self.dataset_cfgs, "batch_size": batch_size,
                                   "num_workers": num_workers,
                                   "num_gt_matches": num_gt_matches, "seed": seed},
                                  logger=False)
        self.datasets: dict[str, Dataset] = {}

    def setup(self, stage: str | None = None) -> None:
        for name, cfg in self.dataset_cfgs.items():
            if cfg is not None and name not in self.datasets:
                self.datasets[name] = WithGTMatches(instantiate(cfg),
                                                    num=self.hparams.num_gt_matches,
                                                    seed=self.hparams.seed)
