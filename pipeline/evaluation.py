"""Evaluate fitted models on windows: metrics on the clean test set and the noise sweep."""

from __future__ import annotations

import time

import numpy as np

from pipeline.metrics import balanced_accuracy, classification_metrics, confusion_matrix
from pipeline.windowing import Windows


def evaluate(model, test: Windows, n_classes: int) -> tuple[dict, np.ndarray]:
    """Metrics of ``model`` on the labelled test windows, and its predictions (n,)."""
    t0 = time.perf_counter()
    pred = np.asarray(model.predict(test.X)).astype(int)
    seconds = time.perf_counter() - t0
    m = classification_metrics(test.y, pred, test.flight, test.step, n_classes)
    m["predict_seconds"] = seconds
    m["predict_ms_per_1000_windows"] = 1000.0 * seconds / max(len(test), 1) * 1000.0
    return m, pred


def noise_sweep(model, levels, noisy_X: list[np.ndarray], y: np.ndarray, n_classes: int) -> list[dict]:
    """Balanced accuracy at each noise level; noisy_X[i] are the test windows at levels[i]."""
    out = []
    for lv, X in zip(levels, noisy_X):
        pred = np.asarray(model.predict(X)).astype(int)
        out.append({"level": float(lv), "balanced_accuracy": balanced_accuracy(confusion_matrix(y, pred, n_classes))})
    return out
