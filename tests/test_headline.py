"""reports/headline.json: the headline numbers from the detailed reports, and DVC's one metrics file."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
import yaml

from pipeline.reports.headline import (CLOSED_LOOP_KEYS, DECIMALS, DETECTOR_KEYS, HEADLINE_KEYS, METRICS_FILE,
                                       METRICS_SHOW_COLUMNS, headline, metrics_show_width)

ROOT = Path(__file__).resolve().parents[1]


def _reports() -> tuple[dict, dict, dict, dict, dict]:
    rule = {"faulty_flights": 24, "correct_flights": 21, "false_alarms_per_hour": 17.683466,
            "detection_delay_ms_median": 200.0}
    metrics = {"lstm_rf": {"balanced_accuracy": 0.974286927791, "alarm_rule": rule}, "svm": {"balanced_accuracy": 0.5}}
    gen = {"in_distribution_fresh": {"lstm_rf": {"balanced_accuracy": 0.97622297658},
                                     "svm": {"balanced_accuracy": 0.1}},
           "ood_mean": {"lstm_rf": {"balanced_accuracy": 0.96778811019}},
           "real_logs": {"flights": [{"flight_id": "a"}, {"flight_id": "b"}, {"flight_id": "c"}],
                         "false_alarm_flights": 1, "airborne_hours": 0.5}}
    latency = {"models": {"runtime_streaming": {"p50_ms": 0.0420705}, "reference": {"p50_ms": 3.55}},
               "speedup_p50_reference_over_runtime_streaming": 84.3840458}
    export = {"bytes": 90366, "n_trees": 20}
    soak = {"models": {"lstm_rf": {"all": {"false_alarms": 2, "hours": 10.4567}}, "svm": {"all": {"false_alarms": 9}}}}
    recovery = {"headline": {"survival_hexfdi": 0.916666, "survival_none": 1 / 3, "survival_oracle_0": 1.0,
                             "healthy_reallocated": 0}}
    return metrics, gen, latency, export, soak, recovery


def test_headline_numbers_and_their_sources():
    metrics, gen, latency, export, soak, recovery = _reports()
    h = headline(metrics, gen, latency, export, soak=soak, recovery=recovery)
    assert tuple(h) == HEADLINE_KEYS == DETECTOR_KEYS + CLOSED_LOOP_KEYS
    assert h == {"bacc_test": 0.9743, "bacc_fresh": 0.9762, "bacc_ood": 0.9678, "right_motor": 0.875,
                 "fa_per_h": 17.68, "delay_ms": 200.0, "real_fa": 1, "soak_fa": 2, "soak_h": 10.46, "p50_us": 42.07,
                 "npz_bytes": 90366, "surv_hexfdi": 0.9167, "surv_none": 0.3333, "surv_oracle0": 1.0}
    assert json.loads(json.dumps(h)) == h             # plain JSON numbers


def test_missing_numbers_are_none_not_errors():
    metrics, gen, latency, export, soak, recovery = _reports()
    h = headline(metrics)                              # only metrics.json
    assert h["bacc_test"] == 0.9743 and h["delay_ms"] == 200.0
    for k in ("bacc_fresh", "bacc_ood", "real_fa", "soak_fa", "soak_h", "p50_us", "npz_bytes",
              *CLOSED_LOOP_KEYS):
        assert h[k] is None, k
    metrics["lstm_rf"]["alarm_rule"].update(faulty_flights=0, detection_delay_ms_median=None,
                                            false_alarms_per_hour=float("nan"))
    h = headline(metrics, {"ood_mean": {}, "real_logs": {"flights": [], "false_alarm_flights": 0}}, {}, {})
    assert h["right_motor"] is None and h["delay_ms"] is None and h["fa_per_h"] is None
    assert h["bacc_ood"] is None and h["real_fa"] == 0
    assert tuple(headline({})) == HEADLINE_KEYS and set(headline({}).values()) == {None}


def _dvc_metrics_show(values: dict, capsys) -> str:
    """What ``dvc metrics show`` prints for reports/headline.json holding ``values`` (DVC's own table;
    its collection leaves the nulls out)."""
    from dvc.commands.metrics import DEFAULT_PRECISION
    from dvc.compare import show_metrics

    data = {k: v for k, v in values.items() if v is not None}
    show_metrics({"workspace": {"data": {METRICS_FILE: {"data": data}}}}, precision=DEFAULT_PRECISION,
                 round_digits=True)
    return capsys.readouterr().out


def _widest(key: str, int_digits: int) -> float | int:
    """A value of ``key`` printed as wide as its format allows: ``int_digits`` digits before the point,
    then the key's decimals (:data:`DECIMALS`), or an int of ``int_digits`` digits."""
    d = DECIMALS[key]
    if d is None:
        return int("9" * int_digits)
    return float(f"{'9' * int_digits}.{'8' * d}")


def test_dvc_metrics_show_fits_200_columns(capsys):
    keys_only = {k: 0 for k in HEADLINE_KEYS}
    shown = _dvc_metrics_show(keys_only, capsys)
    assert metrics_show_width(keys_only) == max(map(len, shown.splitlines())), shown
    # the widest values each key's format gives: fractions 0.xxxx, the others up to 5 digits before the point
    fractions = {"bacc_test", "bacc_fresh", "bacc_ood", "right_motor", *CLOSED_LOOP_KEYS}
    widest = {k: _widest(k, 1 if k in fractions else 5) for k in HEADLINE_KEYS}
    shown = _dvc_metrics_show(widest, capsys)
    assert metrics_show_width(widest) == max(map(len, shown.splitlines())), shown
    assert metrics_show_width(widest) <= METRICS_SHOW_COLUMNS, shown
    # a measured headline (the default run's numbers) and one with a null, which DVC leaves out
    measured = {"bacc_test": 0.9638, "bacc_fresh": 0.9369, "bacc_ood": 0.9719, "right_motor": 1.0, "fa_per_h": 0.0,
                "delay_ms": 190.0, "real_fa": 0, "soak_fa": 0, "soak_h": 10.24, "p50_us": 21.21, "npz_bytes": 97777,
                "surv_hexfdi": 0.9444, "surv_none": 0.3889, "surv_oracle0": 1.0}
    assert tuple(measured) == HEADLINE_KEYS
    assert metrics_show_width(measured) == 196 == max(map(len, _dvc_metrics_show(measured, capsys).splitlines()))
    assert metrics_show_width({**measured, "real_fa": None}) == 196 - len("real_fa") - 4


def test_keys_are_short_and_flat():
    assert set(DECIMALS) == set(HEADLINE_KEYS) and len(set(HEADLINE_KEYS)) == len(HEADLINE_KEYS)
    for k in HEADLINE_KEYS:
        assert re.fullmatch(r"[a-z0-9_]+", k) and len(k) <= 12, k


def _stages() -> dict:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def _paths(entries) -> list[str]:
    return [e if isinstance(e, str) else next(iter(e)) for e in entries or []]


def test_headline_is_the_only_metrics_file_and_the_other_reports_are_outputs():
    stages = _stages()
    metrics = {p: name for name, s in stages.items() for p in _paths(s.get("metrics"))}
    assert metrics == {"reports/headline.json": "report"}
    for name, s in stages.items():
        for e in s.get("outs") or []:
            path = e if isinstance(e, str) else next(iter(e))
            if path.startswith("reports/") and path.endswith(".json"):
                assert isinstance(e, dict) and e[path].get("cache") is False, (name, path)
    report = stages["report"]
    assert {"reports/metrics.json", "reports/generalization.json", "reports/latency.json", "reports/export.json",
            "pipeline/reports/headline.py"} <= set(_paths(report["deps"]))
    assert "reports/headline.json" in _paths(stages["track"]["deps"])   # track logs it


@pytest.mark.slow
def test_report_stage_writes_the_headline_of_the_pipelines_reports(pipeline_repo, tmp_path, monkeypatch):
    """The report stage on the reports the shared tiny pipeline computed (the test run's own, not
    the committed ones): the headline numbers are those reports' numbers."""
    from pipeline.stages import report

    names = ("metrics", "generalization", "latency", "export")
    (tmp_path / "reports").mkdir()
    for n in names:
        shutil.copy(pipeline_repo.path / f"reports/{n}.json", tmp_path / f"reports/{n}.json")
    monkeypatch.chdir(tmp_path)
    assert report.main() == 0
    h = json.loads(Path("reports/headline.json").read_text())
    assert sorted(h) == sorted(HEADLINE_KEYS) and "| lstm_rf |" in Path("reports/tables.md").read_text()
    src = {n: json.loads(Path(f"reports/{n}.json").read_text()) for n in names}
    det = src["metrics"]["lstm_rf"]
    assert h["bacc_test"] == pytest.approx(det["balanced_accuracy"], abs=5e-5)
    assert h["bacc_ood"] == pytest.approx(src["generalization"]["ood_mean"]["lstm_rf"]["balanced_accuracy"],
                                             abs=5e-5)
    assert h["fa_per_h"] == pytest.approx(det["alarm_rule"]["false_alarms_per_hour"], abs=5e-3)
    assert h["p50_us"] == pytest.approx(1000 * src["latency"]["models"]["runtime_streaming"]["p50_ms"], abs=5e-3)
    assert h["npz_bytes"] == src["export"]["bytes"]
    assert metrics_show_width(h) <= METRICS_SHOW_COLUMNS
