"""Tracking helpers: store location, flattening, the champion gate."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.params import ParamError
from pipeline.tracking import GateConfig, champion_gate, flatten, numeric_metrics, store_root, tracking_uri


def test_store_root_escapes_dvc_temp_copies(monkeypatch, tmp_path):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    temp = tmp_path / "repo" / ".dvc" / "tmp" / "exps" / "tmpab12" 
    assert store_root(temp) == (tmp_path / "repo").resolve()
    assert store_root(tmp_path / "repo") == (tmp_path / "repo").resolve()
    assert tracking_uri(temp) == f"sqlite:///{(tmp_path / 'repo').resolve() / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert tracking_uri(temp) == "http://127.0.0.1:5999"


def test_flatten_and_numeric_metrics():
    assert flatten({"a": {"b": 1, "c": {"d": [1, 2]}}, "e": None}) == {"a.b": 1, "a.c.d": [1, 2], "e": None}
    m = numeric_metrics({"m": {"acc": 0.9, "per_class": [1.0, None, 0.5], "name": "x", "flag": True, "nan": float("nan")}})
    assert m == {"m.acc": 0.9, "m.per_class.0": 1.0, "m.per_class.2": 0.5}


def score(ba, fa=0.0, lat=0.05):
    return {"balanced_accuracy": ba, "false_alarms_per_hour": fa, "latency_p50_ms": lat}


def test_champion_gate_margin_false_alarms_and_latency():
    cfg = GateConfig(balanced_accuracy_margin=0.01, latency_budget_ms=1.0)
    assert champion_gate(score(0.5), None, cfg) == (True, "first registered version; latency p50 0.0500 ms <= budget 1 ms")
    assert champion_gate(score(0.91), score(0.90), cfg)[0] is True
    assert champion_gate(score(0.895), score(0.90), cfg)[0] is True       # within the margin
    ok, why = champion_gate(score(0.88), score(0.90), cfg)
    assert not ok and "worse than margin 0.01" in why
    ok, why = champion_gate(score(0.95, fa=2.0), score(0.90, fa=1.0), cfg)
    assert not ok and "false alarms 2/h > champion 1/h" in why
    ok, why = champion_gate(score(0.95, lat=1.5), score(0.90), cfg)
    assert not ok and "budget" in why
    ok, why = champion_gate(score(0.95, lat=None), None, cfg)
    assert not ok and "latency unknown" in why
    # no margin: a tie passes (not worse), a loss fails; false alarms can be switched off
    assert champion_gate(score(0.90), score(0.90))[0] is True
    assert champion_gate(score(0.8999), score(0.90))[0] is False
    assert champion_gate(score(0.95, fa=3.0), score(0.9, fa=1.0), GateConfig(no_more_false_alarms=False))[0] is True
    assert champion_gate(score(0.95, fa=None), score(0.9, fa=1.0))[0] is True  # no healthy time: not comparable


@pytest.mark.parametrize("bad, key", [({"balanced_accuracy_margin": -0.1}, "balanced_accuracy_margin"),
                                      ({"balanced_accuracy_margin": "x"}, "balanced_accuracy_margin"),
                                      ({"latency_budget_ms": 0}, "latency_budget_ms"),
                                      ({"no_more_false_alarms": "yes"}, "no_more_false_alarms"),
                                      ({"margin": 0.1}, "margin")])
def test_gate_params_are_checked(bad, key):
    with pytest.raises(ParamError, match=key):
        GateConfig.from_params(bad)
    assert GateConfig.from_params(None) == GateConfig()
