"""The benchmark core: evaluate(), BenchmarkResult, JSON round trip, format_table."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twoview.data import SyntheticTwoView
from twoview.estimators import Estimator, EstimatorResult, build
from twoview.evaluation import BenchmarkResult, evaluate, format_table, load_results

SCHEMA = {"benchmark", "estimator", "settings", "n_pairs", "auc@5", "auc@10", "auc@20",
          "median_error", "failures", "per_pair"}


@pytest.fixture(scope="module")
def tiny() -> SyntheticTwoView:
    return SyntheticTwoView("synthetic_easy", seed=0, num_pairs=6, num_matches=(100, 200))


class AlwaysFails(Estimator):
    name = "always_fails"

    def _estimate(self, x0, x1, K0, K1, tau):
        return EstimatorResult.failure("on purpose")


def test_evaluate_schema_and_lengths(tiny):
    res = evaluate(build("magsac_px", threshold_px=0.8), tiny, max_pairs=4, progress=False)
    assert (res.benchmark, res.estimator, res.n_pairs) == ("synthetic_easy", "magsac_px", 4)
    d = res.to_json_dict()
    assert set(d) == SCHEMA and d["settings"] == {"threshold_px": 0.8}
    assert d["n_pairs"] == len(d["per_pair"]) == 4
    assert [p["id"] for p in d["per_pair"]] == [f"synthetic_easy/{i:06d}" for i in range(4)]
    assert all(set(p) == {"id", "err_R", "err_t", "time_s"} for p in d["per_pair"])
    assert 0.0 <= d["auc@5"] <= d["auc@10"] <= d["auc@20"] <= 1.0
    assert d["failures"] == 0 and d["median_error"] < 5.0
    assert res.ms_per_pair > 0
    json.dumps(d, allow_nan=False)


def test_evaluate_batched_matches_unbatched(tiny):
    est = build("lsq")
    one = evaluate(est, tiny, progress=False)
    two = evaluate(est, tiny, batch_size=4, progress=False, benchmark="tiny")
    assert one.n_pairs == two.n_pairs == len(tiny) and two.benchmark == "tiny"
    np.testing.assert_allclose(one.errors, two.errors)


def test_evaluate_counts_failures(tiny):
    res = evaluate(AlwaysFails(), tiny, max_pairs=3, progress=False)
    assert res.failures == 3 and res.auc == {5: 0.0, 10: 0.0, 20: 0.0}
    assert math.isinf(res.median_error)
    d = res.to_json_dict()
    assert d["median_error"] is None and d["per_pair"][0]["err_R"] is None
    assert d["per_pair"][0]["failure"] == "on purpose" and res.failure_kinds() == {
        "on purpose": (3, "on purpose")}


class FailsInOpenCV(Estimator):
    name = "fails_in_opencv"

    def _estimate(self, x0, x1, K0, K1, tau):
        import cv2

        raise cv2.error("OpenCV(5.1.0) solvePoly: Assertion failed")


def test_a_flagged_failure_keeps_its_kind_and_reason_through_json(tiny, tmp_path):
    res = evaluate(FailsInOpenCV(), tiny, max_pairs=2, progress=False)
    ((kind, (count, reason)),) = res.failure_kinds().items()
    assert kind == "cv2.error" and count == 2
    assert reason.startswith("cv2.error: ") and "solvePoly" in reason
    back = BenchmarkResult.from_json_dict(json.loads(json.dumps(res.to_json_dict())))
    assert back.failure_kinds() == {kind: (2, reason)}
    ok = evaluate(build("lsq"), tiny, max_pairs=2, progress=False)
    assert ok.failure_kinds() == {} and "failure" not in ok.to_json_dict()["per_pair"][0]


def test_evaluate_rejects_empty(tiny):
    with pytest.raises(ValueError, match="no pairs"):
        evaluate(build("lsq"), tiny, max_pairs=0, progress=False)
    with pytest.raises(ValueError, match="batch_size"):
        evaluate(build("lsq"), tiny, batch_size=0, progress=False)


def _manual() -> BenchmarkResult:
    return BenchmarkResult("synthetic_hard", "ihls", per_pair=[
        {"id": "a", "err_R": 1.0, "err_t": 3.0, "time_s": 0.01},
        {"id": "b", "err_R": math.inf, "err_t": math.inf, "time_s": 0.02},
        {"id": "c", "err_R": 12.0, "err_t": 0.5, "time_s": 0.03},
    ])


def test_summary_properties():
    res = _manual()
    np.testing.assert_allclose(res.errors, [3.0, math.inf, 12.0])
    assert res.failures == 1 and res.median_error == 12.0
    assert res.ms_per_pair == pytest.approx(20.0)
    # AUC of errors {3, 12, inf}: recall 1/3 from 3 degrees on.
    assert res.auc[5] == pytest.approx((1 / 3) * (2 / 5) + (1 / 6) * (3 / 5))


def test_json_round_trip_with_inf(tmp_path):
    res = _manual()
    path = res.write_json(tmp_path / "out" / "result.json")
    text = path.read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    back = load_results(path)
    assert back.to_json_dict() == res.to_json_dict()
    assert back.per_pair == res.per_pair and math.isinf(back.per_pair[1]["err_t"])
    bad = {k: v for k, v in res.to_json_dict().items() if k != "per_pair"}
    with pytest.raises(ValueError, match="per_pair"):
        BenchmarkResult.from_json_dict(bad)


def test_settings_round_trip_and_old_files_without_them(tiny, tmp_path):
    res = evaluate(build("ihls"), tiny, max_pairs=2, progress=False)
    assert res.settings == {"init": "magsac", "magsac_threshold_px": 0.75}
    back = load_results(res.write_json(tmp_path / "r.json"))
    assert back.settings == res.settings
    old = {k: v for k, v in res.to_json_dict().items() if k != "settings"}
    assert BenchmarkResult.from_json_dict(old).settings == {}


def test_format_table_shows_each_estimators_settings():
    rows = [BenchmarkResult("hard", "poselib", settings={"threshold_px": 2.0}, per_pair=[
        {"id": "a", "err_R": 0.5, "err_t": 0.7, "time_s": 0.005}]),
        BenchmarkResult("hard", "lsq", per_pair=[
            {"id": "a", "err_R": 9.0, "err_t": 0.7, "time_s": 0.005}])]
    lines = format_table(rows).splitlines()
    assert lines[0].split()[:3] == ["benchmark", "estimator", "settings"]
    assert lines[2].split()[:4] == ["hard", "poselib", "threshold_px=2",
                                    f"{100 * rows[0].auc[5]:.2f}"]
    assert lines[3].split()[:3] == ["hard", "lsq", "0.00"]  # no settings: an empty cell
    md = format_table(rows, markdown=True).splitlines()
    assert "| threshold_px=2 |" in md[2] and len({len(line) for line in md}) == 1


def test_format_table_rows():
    ok = BenchmarkResult("synthetic_easy", "magsac", per_pair=[
        {"id": "a", "err_R": 0.5, "err_t": 0.7, "time_s": 0.005}])
    results = [_manual(), ok]
    table = format_table(results)
    lines = table.splitlines()
    assert len(lines) == 4 and "AUC@5" in lines[0] and "ms/pair" in lines[0]
    assert len({len(line) for line in lines}) == 1  # aligned
    assert lines[2].split()[:2] == ["synthetic_hard", "ihls"]
    assert lines[3].split()[:2] == ["synthetic_easy", "magsac"]
    assert lines[3].split()[2] == f"{100 * ok.auc[5]:.2f}"
    md = format_table(results, markdown=True).splitlines()
    assert all(line.startswith("| ") and line.endswith(" |") for line in md)
    assert set(md[1]) <= {"|", "-", ":", " "} and "| ihls " in md[2]


@pytest.mark.slow
def test_ihls_close_to_magsac_on_synthetic_easy():
    ds = SyntheticTwoView("synthetic_easy", seed=0)
    results = [evaluate(build(n), ds, max_pairs=100, progress=False) for n in ("magsac", "ihls")]
    print("\n" + format_table(results))
    assert results[1].auc[5] >= results[0].auc[5] - 0.05


def test_failures_group_by_kind_whatever_their_counts(tiny):
    res = evaluate(AlwaysFails(), tiny, max_pairs=3, progress=False)
    for p, n in zip(res.per_pair, (4, 0, 4), strict=True):
        p["failure"] = f"too_few_matches: {n} < 5 matches"
    assert res.failure_kinds() == {"too_few_matches": (3, "too_few_matches: 4 < 5 matches")}
