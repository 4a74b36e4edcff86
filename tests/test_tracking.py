"""Tracking helpers: store location, flattening, the champion gate."""

from __future__ import annotations

from pathlib import Path

from pipeline.tracking import champion_gate, flatten, numeric_metrics, store_root, tracking_uri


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


def test_champion_gate():
    assert champion_gate(0.5, None) == (True, "first registered version")
    assert champion_gate(0.91, 0.90)[0] is True
    assert champion_gate(0.90, 0.90)[0] is False  # must beat, not tie
    assert champion_gate(0.80, 0.90)[0] is False
