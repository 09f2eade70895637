"""The protocol: every classic estimator's threshold in its config is the `chosen` value of
the committed validation sweep (conf/protocol/<name>.json), and the config names the sweep's
command; results report the threshold."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from optional_extras import needs_extra

REPO = Path(__file__).resolve().parents[2]
CONF = REPO / "conf"
SCRIPT = REPO / "scripts" / "sweep_threshold.py"
SWEPT = {"ransac": "threshold_px", "magsac_px": "threshold_px", "poselib": "threshold_px",
         "ihls": "magsac_threshold_px", "superansac": "threshold_px"}
"""Estimator config -> the parameter chosen on the validation stream."""
NEEDS = {"superansac": "superansac"}
"""Estimator config -> the optional extra that building it needs."""


def _built(names: list[str]) -> list:
    """``names`` as parameters; those that need a missing extra skip, naming it."""
    return [pytest.param(n, marks=needs_extra(NEEDS[n])) if n in NEEDS else n for n in names]


def _sweep_module():
    spec = importlib.util.spec_from_file_location("sweep_threshold", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _record(name: str) -> dict:
    path = CONF / "protocol" / f"{name}.json"
    assert path.exists(), f"{path} missing: run the command in conf/estimator/{name}.yaml"
    return json.loads(path.read_text())


@pytest.mark.parametrize("name", sorted(SWEPT))
def test_config_value_is_the_sweeps_choice(name: str) -> None:
    record = _record(name)
    cfg = OmegaConf.load(CONF / "estimator" / f"{name}.yaml")
    assert record["estimator"] == name and record["param"] == SWEPT[name]
    assert float(cfg[SWEPT[name]]) == record["chosen"]
    assert record["chosen"] == _sweep_module().choose(record["rows"])  # the documented rule
    assert record["chosen"] in [r["value"] for r in record["rows"]]


@pytest.mark.parametrize("name", sorted(SWEPT))
def test_sweep_is_on_validation_and_its_command_is_in_the_config(name: str) -> None:
    record = _record(name)
    assert record["split"] == "val" and record["preset"] == "synthetic_hard"
    assert record["num_pairs"] == 200 and record["bootstrap"] > 0
    assert f"--out conf/protocol/{name}.json" in record["command"]
    text = (CONF / "estimator" / f"{name}.yaml").read_text()
    assert record["command"] in text, f"conf/estimator/{name}.yaml must name its sweep command"


LEARNED = "learned_schedule"
"""The validation sweep of the learned estimator's test-time knobs."""
FAST_TOLERANCE = 1.0
"""The speed preset (conf/estimator/learned_fast.yaml): the fastest swept setting within this
many AUC@5 points of the best one."""


def test_every_committed_sweep_belongs_to_a_swept_config() -> None:
    assert {p.stem for p in (CONF / "protocol").glob("*.json")} == set(SWEPT) | {LEARNED}


def _learned_knobs(name: str) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "estimator" / f"{name}.yaml"))
    return {k: v for k, v in cfg.items() if k not in ("_target_", "name", "ckpt")}


def test_learned_knobs_are_the_validation_choices() -> None:
    record = _record(LEARNED)
    assert record["estimator"] == "learned" and record["split"] == "val"
    assert record["preset"] == "synthetic_hard" and record["num_pairs"] >= 500
    assert record["command"].startswith("python scripts/sweep_threshold.py --estimator learned")
    assert f"--out conf/protocol/{LEARNED}.json" in record["command"]
    knobs = _learned_knobs("learned")
    for key, value in record["chosen"].items():
        assert knobs[key] == value, f"learned.yaml {key}={knobs[key]}, the sweep chose {value}"
    assert record["command"] in (CONF / "estimator" / "learned.yaml").read_text()
    sweep = _sweep_module()
    assert record["chosen"] == sweep.choose_fastest(record["rows"], record["reference"],
                                                    record["tolerance"])["settings"]


def test_the_speed_preset_is_the_fastest_setting_near_the_best() -> None:
    record = _record(LEARNED)
    fast = _sweep_module().choose_fastest(record["rows"], None, FAST_TOLERANCE)["settings"]
    knobs = _learned_knobs("learned_fast")
    defaults = _learned_knobs("learned")
    assert {**defaults, **knobs} == {**defaults, **fast}
    assert set(knobs) <= set(fast), "learned_fast.yaml writes only what it changes"


@pytest.mark.parametrize("name", _built(sorted(SWEPT)))
def test_the_estimator_reports_the_chosen_value(name: str) -> None:
    est = _sweep_module().build_from_config(name, {SWEPT[name]: 0.6})
    assert est.settings()[SWEPT[name]] == 0.6


def test_settings_name_a_missing_attribute() -> None:
    from twoview.estimators import build

    est = build("lsq")
    assert est.settings() == {}
    est.reported = ("head.iterations",)
    with pytest.raises(AttributeError, match="'lsq' reports 'head.iterations'"):
        est.settings()
