"""GeometryHead.eval_iterations: more (shared-weight) refinement steps in eval mode only."""

from __future__ import annotations

import pytest
import torch

from twoview.data import SyntheticTwoView, collate_pairs
from twoview.models import INIT_CHANNELS, REF_CHANNELS, GeometryHead, IHLSSolver, WeightNet


@pytest.fixture(scope="module")
def batch() -> dict:
    """2 pairs, 32..64 matches (padded to 64)."""
    ds = SyntheticTwoView("train", num_pairs=2, num_matches=(32, 64), max_matches=64)
    return collate_pairs([ds[i] for i in range(2)])


def _head(eval_iterations: int | None) -> GeometryHead:
    torch.manual_seed(0)
    return GeometryHead(
        WeightNet(INIT_CHANNELS, (8, 8)), WeightNet(REF_CHANNELS, (8, 8)),
        IHLSSolver(max_iters=50), iterations=2, eval_iterations=eval_iterations,
    )


def _run(head: GeometryHead, b: dict) -> dict:
    return head(b["x0"], b["x1"], b["tau"], b["mask"], b["K0"], b["K1"])


def test_eval_mode_runs_more_steps_train_mode_does_not(batch):
    torch.set_num_threads(1)
    head = _head(eval_iterations=5)
    assert head.training and head.num_steps == 2
    with torch.no_grad():
        out_train = _run(head, batch)
        head.eval()
        assert head.num_steps == 5
        out_eval = _run(head, batch)
    assert len(out_train["F"]) == 3 and out_train["iterations"].shape == (2, 2)
    assert len(out_eval["F"]) == 6 and len(out_eval["weights"]) == 6
    assert out_eval["iterations"].shape == (2, 5)


def test_first_steps_match_the_shorter_head(batch):
    """Shared weights: the first M+1 estimates of the longer unroll are the short head's."""
    torch.set_num_threads(1)
    long_head, short_head = _head(eval_iterations=4).eval(), _head(None).eval()
    with torch.no_grad():
        out_long, out_short = _run(long_head, batch), _run(short_head, batch)
    assert len(out_short["F"]) == 3 and len(out_long["F"]) == 5
    for m in range(3):
        torch.testing.assert_close(out_long["F"][m], out_short["F"][m])
        torch.testing.assert_close(out_long["weights"][m], out_short["weights"][m])


def test_eval_iterations_validation_and_repr():
    with pytest.raises(ValueError, match="eval_iterations"):
        _head(eval_iterations=-1)
    head = _head(eval_iterations=0).eval()
    assert head.num_steps == 0 and "eval_iterations=0" in repr(head)
    assert _head(None).eval().num_steps == 2


def test_learned_estimator_sets_the_test_time_steps(batch):
    """build("learned", eval_iterations=M) runs M steps: M = 0 returns the head's F_0."""
    from twoview.estimators import build

    torch.set_num_threads(1)
    head = _head(eval_iterations=None)
    with pytest.raises(ValueError, match="eval_iterations"):
        build("learned", head=head, eval_iterations=-2)
    est = build("learned", head=head, eval_iterations=0)
    assert head.eval_iterations == 0 and head.training  # the train/eval flag is restored
    results = est.estimate_batch(batch)
    with torch.no_grad():
        F0 = _run(head.eval(), batch)["F"][0].double()
    for i, res in enumerate(results):
        torch.testing.assert_close(torch.from_numpy(res.F), F0[i])
    build("learned", head=head, eval_iterations=3)
    assert head.num_steps == 3


def test_solve_last_false_skips_only_the_last_solve(batch):
    """Without the last IHLS solve, the weights are the full unroll's and F stops at F_{M-1}."""
    torch.set_num_threads(1)
    head = _head(eval_iterations=3).eval()
    with torch.no_grad():
        full = _run(head, batch)
        short = head(batch["x0"], batch["x1"], batch["tau"], batch["mask"], batch["K0"],
                     batch["K1"], solve_last=False)
    assert len(short["F"]) == 3 and len(short["weights"]) == 4
    assert short["iterations"].shape == (2, 2)
    for m in range(3):
        torch.testing.assert_close(short["F"][m], full["F"][m])
    for m in range(4):
        torch.testing.assert_close(short["weights"][m], full["weights"][m])


def test_a_given_start_f_is_the_heads_f0_and_steps_overrides_m(batch):
    """start=(B, 3, 3) pixel F: F_0 is that F, g_ref sees its residuals; steps=k runs k steps."""
    torch.set_num_threads(1)
    head = _head(eval_iterations=3).eval()
    with torch.no_grad():
        full = _run(head, batch)
        F0 = full["F"][0].double()
        given = head(batch["x0"], batch["x1"], batch["tau"], batch["mask"], batch["K0"],
                     batch["K1"], start=F0 * 7.0, steps=1)
    assert len(given["F"]) == 2 and given["iterations"].shape == (2, 1)
    torch.testing.assert_close(given["F"][0].double(), F0, atol=1e-10, rtol=0)
    torch.testing.assert_close(given["weights"][1], full["weights"][1], atol=1e-6, rtol=0)
    with torch.no_grad():
        zero = head(batch["x0"], batch["x1"], batch["tau"], batch["mask"], batch["K0"],
                    batch["K1"], start=F0, steps=0)
    assert len(zero["F"]) == 1 and len(zero["weights"]) == 1
    with pytest.raises(ValueError, match=r"start: a given F_0 must be \(B, 3, 3\)"):
        head(batch["x0"], batch["x1"], batch["tau"], batch["mask"], start=F0[:1])
    with pytest.raises(ValueError, match="steps"):
        head(batch["x0"], batch["x1"], batch["tau"], batch["mask"], start=F0, steps=-1)


def test_a_given_gamma0_replaces_g_init(batch):
    """gamma0 from an earlier call gives the same outputs without running g_init."""
    torch.set_num_threads(1)
    head = _head(eval_iterations=2).eval()
    with torch.no_grad():
        full = _run(head, batch)
        head.g_init.forward = None  # must not be called
        again = head(batch["x0"], batch["x1"], batch["tau"], batch["mask"], batch["K0"],
                     batch["K1"], gamma0=full["weights"][0])
    del head.g_init.forward
    for a, b in zip(full["F"] + full["weights"], again["F"] + again["weights"], strict=True):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)
    with pytest.raises(ValueError, match=r"gamma0: must be \(B, N\)"):
        head(batch["x0"], batch["x1"], batch["tau"], batch["mask"],
             gamma0=full["weights"][0][:, :5])
