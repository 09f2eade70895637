"""Tests for twoview.metrics: pose_auc, pose_error and the DDP-aware PoseAUC metric."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from twoview.metrics import PoseAUC, hash_pair_ids, pose_auc, pose_error

INF = math.inf

# errors [1, 2, 100] -> curve points e = [0, 1, 2, 100], recall = [0, 1/3, 2/3, 1].
# thr 5:  x = [0, 1, 2, 5],  y = [0, 1/3, 2/3, 2/3]
#         area = (0 + 1/3)/2 * 1 + (1/3 + 2/3)/2 * 1 + 2/3 * 3 = 1/6 + 1/2 + 2 = 8/3 -> 8/15
# thr 10: area = 1/6 + 1/2 + 2/3 * 8 = 6 -> 6/10 = 3/5
# thr 20: area = 1/6 + 1/2 + 2/3 * 18 = 38/3 -> 38/60 = 19/30
EXPECTED_1_2_100 = {5: 8 / 15, 10: 3 / 5, 20: 19 / 30}


def _assert_auc(got: dict, expected: dict) -> None:
    assert list(got) == list(expected)
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, abs=1e-12), k


class TestPoseAUC:
    def test_hand_computed(self):
        _assert_auc(pose_auc([1.0, 2.0, 100.0]), EXPECTED_1_2_100)

    def test_order_does_not_matter(self):
        _assert_auc(pose_auc([100.0, 1.0, 2.0]), EXPECTED_1_2_100)

    def test_all_zero_is_one(self):
        _assert_auc(pose_auc([0.0] * 4), {5: 1.0, 10: 1.0, 20: 1.0})

    def test_all_inf_is_zero(self):
        _assert_auc(pose_auc([INF] * 3), {5: 0.0, 10: 0.0, 20: 0.0})

    def test_inf_counts_as_failure(self):
        # [1, 2, inf] has the same curve as [1, 2, 100] below 20 degrees; dropping the inf
        # instead would give [1, 2]: recall [0, 1/2, 1], thr 5 area 1/4 + 3/4 + 3 = 4 -> 0.8.
        _assert_auc(pose_auc([1.0, 2.0, INF]), EXPECTED_1_2_100)
        assert pose_auc([1.0, 2.0])[5] == pytest.approx(0.8)

    def test_nan_counts_as_failure(self):
        _assert_auc(pose_auc([1.0, float("nan"), 2.0]), EXPECTED_1_2_100)

    def test_single_perfect_pair(self):
        # e = [0, 0], recall = [0, 1]; x = [0, 0, thr], y = [0, 1, 1] -> area thr -> 1.
        assert pose_auc([0.0], thresholds=(5,)) == {5: 1.0}

    def test_custom_thresholds_honoured(self):
        # errors [1, 2, 100], thr 1: searchsorted is left-sided, so e = 1 is not < 1 and
        # x = [0, 1], y = [0, 0] -> 0. thr 3: x = [0, 1, 2, 3], y = [0, 1/3, 2/3, 2/3]
        # -> 1/6 + 1/2 + 2/3 = 4/3 -> 4/9. thr 1.5: x = [0, 1, 1.5], y = [0, 1/3, 1/3]
        # -> 1/6 + 1/6 = 1/3 -> 2/9.
        _assert_auc(pose_auc([1.0, 2.0, 100.0], thresholds=(1, 3)), {1: 0.0, 3: 4 / 9})
        _assert_auc(pose_auc([1.0, 2.0, 100.0], thresholds=[1.5]), {1.5: 2 / 9})

    def test_input_types_agree(self):
        errs = [0.5, 3.0, 7.5, 12.0, 25.0, INF]
        ref = pose_auc(errs)
        assert pose_auc(np.array(errs)) == ref
        assert pose_auc(np.array(errs, dtype=np.float32)) == ref
        assert pose_auc(torch.tensor(errs, dtype=torch.float64)) == ref
        assert pose_auc(torch.tensor(errs, requires_grad=True)) == ref

    @pytest.mark.parametrize(
        "errors, thresholds",
        [
            ([], (5,)),
            ([[1.0, 2.0]], (5,)),
            ([-1.0], (5,)),
            ([1.0], ()),
            ([1.0], (0,)),
            ([1.0], (INF,)),
        ],
    )
    def test_invalid_inputs(self, errors, thresholds):
        with pytest.raises(ValueError):
            pose_auc(errors, thresholds)

    def test_empty_torch_raises(self):
        with pytest.raises(ValueError, match="at least one"):
            pose_auc(torch.empty(0))


class TestPoseError:
    def test_numpy_and_list(self):
        out = pose_error([1.0, 5.0, INF], np.array([3.0, 2.0, 0.0]))
        assert isinstance(out, np.ndarray)
        np.testing.assert_array_equal(out, [3.0, 5.0, INF])

    def test_torch(self):
        out = pose_error(torch.tensor([1.0, 5.0]), torch.tensor([3.0, 2.0]))
        assert isinstance(out, torch.Tensor)
        torch.testing.assert_close(out, torch.tensor([3.0, 5.0]))

    def test_nan_propagates_and_fails(self):
        out = pose_error(torch.tensor([float("nan"), 1.0]), torch.tensor([1.0, 2.0]))
        assert torch.isnan(out[0])
        assert pose_auc(out, (5,)) == pose_auc([INF, 2.0], (5,))

    def test_shape_mismatch(self):
        with pytest.raises(ValueError):
            pose_error([1.0, 2.0], [1.0])


# 10 pairs, errors chosen so that every threshold sees a different subset.
ERR_R = torch.tensor([0.5, 1.0, 3.0, 4.0, 6.0, 9.0, 12.0, 18.0, 30.0, INF], dtype=torch.float64)
ERR_T = torch.tensor([1.5, 0.2, 2.0, 7.0, 1.0, 9.5, 3.0, 25.0, 1.0, 0.0], dtype=torch.float64)
IDS = [f"scene{i:04d}_00/{i}_{i + 1}" for i in range(10)]
REFERENCE = pose_auc(torch.maximum(ERR_R, ERR_T).tolist())


def _check_metric_out(out: dict, n: int) -> None:
    assert set(out) == {"auc@5", "auc@10", "auc@20", "n_pairs"}
    assert int(out["n_pairs"]) == n
    for thr in (5, 10, 20):
        assert float(out[f"auc@{thr}"]) == pytest.approx(REFERENCE[thr], abs=1e-12)


class TestPoseAUCMetric:
    def test_matches_function(self):
        m = PoseAUC()
        m.update(ERR_R[:4], ERR_T[:4], IDS[:4])
        m.update(ERR_R[4:], ERR_T[4:], IDS[4:])
        _check_metric_out(m.compute(), 10)
        assert m.n_pairs == 10

    def test_dedup_same_pair_twice(self):
        m = PoseAUC()
        m.update(ERR_R, ERR_T, IDS)
        m.update(ERR_R[:3], ERR_T[:3], IDS[:3])  # DistributedSampler-style padding
        _check_metric_out(m.compute(), 10)

    def test_dedup_keeps_first_occurrence(self):
        m = PoseAUC(thresholds=(5,))
        m.update(torch.tensor([1.0]), torch.tensor([0.0]), ["p"])
        m.update(torch.tensor([50.0]), torch.tensor([0.0]), ["p"])
        out = m.compute()
        assert int(out["n_pairs"]) == 1
        assert float(out["auc@5"]) == pytest.approx(pose_auc([1.0], (5,))[5])

    def test_custom_thresholds_keys(self):
        m = PoseAUC(thresholds=(1, 3))
        m.update(torch.tensor([1.0, 2.0, 100.0]), torch.zeros(3), ["a", "b", "c"])
        out = m.compute()
        assert set(out) == {"auc@1", "auc@3", "n_pairs"}
        assert float(out["auc@3"]) == pytest.approx(4 / 9)

    def test_merge_state_equals_single_pass(self):
        a, b = PoseAUC(), PoseAUC()
        a.update(ERR_R[:6], ERR_T[:6], IDS[:6])
        b.update(ERR_R[5:], ERR_T[5:], IDS[5:])  # pair 5 on both
        a.merge_state(b)
        _check_metric_out(a.compute(), 10)

    def test_reset(self):
        m = PoseAUC()
        m.update(ERR_R, ERR_T, IDS)
        m.reset()
        assert m.n_pairs == 0
        with pytest.raises(RuntimeError, match="no pairs"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torchmetrics warns on compute before update
            m.compute()

    def test_no_updates_raises(self):
        with pytest.raises(RuntimeError, match="no pairs"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            PoseAUC().compute()

    def test_bad_update(self):
        m = PoseAUC()
        with pytest.raises(ValueError):
            m.update(ERR_R[:3], ERR_T[:3], IDS[:2])
        with pytest.raises(TypeError):
            m.update(ERR_R[:1], ERR_T[:1], "scene0000_00/0_1")

    def test_hash_is_stable(self):
        # Pinned values: the hash must not depend on the process (Python's hash() does).
        got = hash_pair_ids(["scene0707_00/15_585", "a"])
        assert got.dtype == torch.int64
        assert got.tolist() == [-1794828678837845669, 3405396810240292928]


def _ddp_worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    dist.init_process_group(
        "gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size
    )
    try:
        # Disjoint halves, and each rank repeats one pair of the other half (sampler padding).
        idx = [0, 1, 2, 3, 4, 5] if rank == 0 else [5, 6, 7, 8, 9, 0]
        m = PoseAUC()
        m.update(ERR_R[idx[:3]], ERR_T[idx[:3]], [IDS[i] for i in idx[:3]])
        m.update(ERR_R[idx[3:]], ERR_T[idx[3:]], [IDS[i] for i in idx[3:]])
        out = m.compute()  # syncs across ranks
        torch.save({k: v.clone() for k, v in out.items()}, Path(out_dir) / f"rank{rank}.pt")
        # After compute the local (unsynced) state is restored.
        assert m.n_pairs == 6
    finally:
        dist.destroy_process_group()


def test_ddp_sync_two_processes(tmp_path):
    if not dist.is_available() or not dist.is_gloo_available():
        pytest.skip("torch.distributed with gloo is not available")
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "pg_init"), str(tmp_path)), nprocs=2, join=True)
    for rank in (0, 1):
        out = torch.load(tmp_path / f"rank{rank}.pt", weights_only=True)
        _check_metric_out(out, 10)
