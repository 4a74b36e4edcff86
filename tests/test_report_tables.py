"""reports/tables.md is built from metrics.json: edit the metrics, the table follows."""

from __future__ import annotations

import copy

import numpy as np

from pipeline.evaluation.metrics import classification_metrics
from pipeline.reports.tables import build_tables


def _metrics():
    steps = np.arange(40)
    y = np.concatenate([np.zeros(40), np.where(steps >= 10, 1, 0), np.where(steps >= 10, 2, 0)]).astype(int)
    p = y.copy()
    p[55:60] = 2
    fl = np.repeat(["h", "a", "b"], 40)
    st = np.tile(steps, 3)
    good = classification_metrics(y, p, fl, st, 3)
    good.update(status="ok", fit_seconds=1.5, fit_peak_rss_increase_mb=12.0, predict_ms_per_1000_windows=3.2,
                n_parameters=100, note="")
    return {"lstm_rf": good, "svm": {**copy.deepcopy(good), "note": "RBF SVC fitted on 5000 of 30000 windows"},
            "mlp": {"status": "failed", "error": "RuntimeError: out of memory"}}


def test_tables_follow_metrics():
    m = _metrics()
    md = build_tables(m)
    ba = m["lstm_rf"]["balanced_accuracy"]
    assert f"| lstm_rf | {ba:.3f} |" in md
    assert "thesis" in md and "0.968" in md  # the thesis's Table 3.1 value beside ours
    m["lstm_rf"]["balanced_accuracy"] = 0.1234
    md2 = build_tables(m)
    assert "| lstm_rf | 0.123 |" in md2 and md2 != md


def test_misclassified_healthy_runs_are_not_called_false_alarms():
    m = _metrics()
    m["lstm_rf"]["misclassified_healthy_runs_per_hour"] = 590.877
    md = build_tables(m)
    section = md.split("## Misclassified healthy windows (per-window verdict, no alarm rule)")[1].split("##")[0]
    assert "| model | misclassified healthy runs / healthy hour | runs |" in section
    assert "| lstm_rf | 590.9 |" in section and "false alarm" not in section.lower()


def test_failed_model_is_reported_and_others_still_shown():
    md = build_tables(_metrics())
    assert "## Models that failed" in md and "| mlp | RuntimeError: out of memory |" in md
    assert "| svm |" in md and "RBF SVC fitted on 5000" in md
    # the delay table gives median [q25-q75] (detected/flights)
    assert "(1/1)" in md


def test_a_baseline_that_fails_is_reported_and_the_others_run(monkeypatch):
    from pipeline.models import baselines as B
    from pipeline.stages.baselines import run_baselines

    class Broken(B.LogisticRegressionBaseline):
        def fit(self, X, y, sample_weight=None):
            raise RuntimeError("solver exploded")

    monkeypatch.setitem(B.BASELINES, "broken", Broken)
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1], 50)
    X = rng.standard_normal((100, 4, 6)).astype(np.float32)
    X[y == 1, :, 0] += 3
    preds, report = run_baselines([("broken", {}), ("logistic_regression", {})], X, y, None, X, [X, X + 0.1])
    assert report["broken"]["status"] == "failed" and "solver exploded" in report["broken"]["error"]
    assert report["logistic_regression"]["status"] == "ok"
    assert set(preds) == {"logistic_regression__test", "logistic_regression__noise_0", "logistic_regression__noise_1"}
    assert (preds["logistic_regression__test"] == y).mean() > 0.9
