"""Evaluate fitted models on windows: metrics on the clean test set and the noise sweep."""

from __future__ import annotations

import time

import numpy as np

from hexfdi_runtime.alarm import alarm_settings
from pipeline.evaluation.metrics import (
    alarm_rule_metrics,
    alarm_startup_steps,
    balanced_accuracy,
    classification_metrics,
    confusion_matrix,
)
from pipeline.prep.windowing import Windows


def evaluate(model, test: Windows, n_classes: int, alarm: dict | None = None,
             with_context: bool = False) -> tuple[dict, np.ndarray]:
    """Metrics of ``model`` on the labelled test windows, and its predictions (n,).

    With ``alarm`` ({"k", "min_probability"}), also the latched alarm rule's delay and false
    alarms (key ``alarm_rule``), beside the raw per-window verdict's. ``with_context``: the
    model reads the windows' flight context too (``predict_proba(X, C)``, the detector)."""
    t0 = time.perf_counter()
    proba = np.asarray(model.predict_proba(test.X, test.C) if with_context else model.predict_proba(test.X))
    seconds = time.perf_counter() - t0
    k = np.argmax(proba, axis=1)
    pred = np.asarray(model.classes_)[k].astype(int)
    m = classification_metrics(test.y, pred, test.flight, test.step, n_classes)
    m["predict_seconds"] = seconds
    m["predict_ms_per_1000_windows"] = 1000.0 * seconds / max(len(test), 1) * 1000.0
    if alarm is not None:
        keep, rule = test.y >= 0, alarm_settings(alarm)
        m["alarm_rule"] = alarm_rule_metrics(test.y[keep], pred[keep], proba[np.arange(len(k)), k][keep],
                                             test.flight[keep], test.step[keep], int(rule["k"]),
                                             float(rule["min_probability"]),
                                             startup_steps=alarm_startup_steps(rule))
    return m, pred


def noise_sweep(model, levels, noisy_X: list[np.ndarray], y: np.ndarray, n_classes: int,
                noisy_C: list[np.ndarray] | None = None) -> list[dict]:
    """Balanced accuracy at each noise level; noisy_X[i] are the test windows at levels[i] (and
    noisy_C[i] their flight context, for a model that reads one)."""
    out = []
    for i, (lv, X) in enumerate(zip(levels, noisy_X)):
        pred = np.asarray(model.predict(X) if noisy_C is None else model.predict(X, noisy_C[i])).astype(int)
        out.append({"level": float(lv), "balanced_accuracy": balanced_accuracy(confusion_matrix(y, pred, n_classes))})
    return out
