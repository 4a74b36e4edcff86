"""Evaluation metrics (REFERENCE.md section 1), pure functions of labels and predictions.

accuracy = balanced accuracy: mean of the diagonal of the row-normalised confusion matrix
(Eq. 2.14) over the classes present; precision, recall, F1 macro over those classes;
detection delay = 50 Hz steps from fault onset to the first window predicted as the right motor;
false alarms per flight hour = alarm events (a run of consecutive windows predicted faulty counts
once) on healthy flights and pre-onset segments, per hour of such windows.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np
from sklearn.metrics import precision_recall_fscore_support

SAMPLE_RATE_HZ = 50.0


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> np.ndarray:
    """Counts (n_classes, n_classes): rows actual, columns predicted."""
    y_true, y_pred = np.asarray(y_true, int), np.asarray(y_pred, int)
    cm = np.zeros((n_classes, n_classes), dtype=np.int64)
    ok = (y_true >= 0) & (y_true < n_classes) & (y_pred >= 0) & (y_pred < n_classes)
    np.add.at(cm, (y_true[ok], y_pred[ok]), 1)
    return cm


def per_class_accuracy(cm: np.ndarray) -> list[float | None]:
    """Diagonal of the row-normalised confusion matrix; None for classes with no samples."""
    rows = cm.sum(axis=1)
    return [float(cm[i, i] / rows[i]) if rows[i] else None for i in range(len(cm))]


def balanced_accuracy(cm: np.ndarray) -> float:
    acc = [a for a in per_class_accuracy(cm) if a is not None]
    return float(np.mean(acc)) if acc else float("nan")


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def detection_delays(y_true: np.ndarray, y_pred: np.ndarray, flight: np.ndarray, step: np.ndarray) -> list[dict]:
    """Per faulty flight: motor, onset step, delay (steps from the first faulty window to the first
    window predicted as the right motor; None when never detected)."""
    out = []
    y_true, y_pred, flight, step = map(np.asarray, (y_true, y_pred, flight, step))
    for fid in np.unique(flight):
        m = flight == fid
        yt, yp, st = y_true[m], y_pred[m], step[m]
        order = np.argsort(st)
        yt, yp, st = yt[order], yp[order], st[order]
        faulty = np.flatnonzero(yt > 0)
        if not len(faulty):
            continue
        motor = int(yt[faulty[0]])
        start = faulty[0]
        hits = np.flatnonzero((yp[start:] == motor))
        delay = int(st[start + hits[0]] - st[start]) if len(hits) else None
        out.append({"flight_id": str(fid), "motor": motor, "onset_step": int(st[start]), "delay_steps": delay})
    return out


def false_alarms(y_true: np.ndarray, y_pred: np.ndarray, flight: np.ndarray, step: np.ndarray,
                 rate_hz: float = SAMPLE_RATE_HZ) -> dict:
    """Alarm events on healthy windows (healthy flights and pre-onset parts), per flight hour."""
    y_true, y_pred, flight, step = map(np.asarray, (y_true, y_pred, flight, step))
    events, windows = 0, 0
    for fid in np.unique(flight):
        m = (flight == fid) & (y_true == 0)
        if not m.any():
            continue
        order = np.argsort(step[m])
        alarm = (y_pred[m][order] > 0).astype(int)
        st = step[m][order]
        # a new event starts at an alarm window whose predecessor was not an alarming neighbour
        prev_alarm = np.concatenate([[0], alarm[:-1]])
        contiguous = np.concatenate([[False], np.diff(st) == 1])
        events += int(np.sum((alarm == 1) & ~((prev_alarm == 1) & contiguous)))
        windows += int(m.sum())
    hours = windows / rate_hz / 3600.0
    return {"false_alarm_events": events, "healthy_hours": hours,
            "false_alarms_per_hour": float(events / hours) if hours > 0 else None}


def classification_metrics(y_true: np.ndarray, y_pred: np.ndarray, flight: np.ndarray, step: np.ndarray,
                           n_classes: int) -> dict:
    """The metrics.json entry of one model on labelled windows (labels >= 0)."""
    y_true, y_pred = np.asarray(y_true, int), np.asarray(y_pred, int)
    keep = y_true >= 0
    y_true, y_pred, flight, step = y_true[keep], y_pred[keep], np.asarray(flight)[keep], np.asarray(step)[keep]
    cm = confusion_matrix(y_true, y_pred, n_classes)
    present = [c for c in range(n_classes) if cm[c].sum() > 0]
    p, r, f, _ = precision_recall_fscore_support(y_true, y_pred, labels=present, average="macro", zero_division=0)
    delays = detection_delays(y_true, y_pred, flight, step)
    per_motor = {}
    for motor in range(1, n_classes):
        d = [x["delay_steps"] for x in delays if x["motor"] == motor and x["delay_steps"] is not None]
        n = sum(1 for x in delays if x["motor"] == motor)
        per_motor[str(motor)] = {
            "median": _median(d),
            "q25": float(np.percentile(d, 25)) if d else None,
            "q75": float(np.percentile(d, 75)) if d else None,
            "flights": n,
            "detected": len(d),
        }
    all_d = [x["delay_steps"] for x in delays if x["delay_steps"] is not None]
    fa = false_alarms(y_true, y_pred, flight, step)
    return {
        "balanced_accuracy": balanced_accuracy(cm),
        "precision": float(p),
        "recall": float(r),
        "f1": float(f),
        "per_class_accuracy": per_class_accuracy(cm),
        "confusion_matrix": cm.tolist(),
        "detection_delay_steps_median": _median(all_d),
        "detection_delay_steps_per_motor": per_motor,
        "faulty_flights": len(delays),
        "missed_flights": sum(1 for x in delays if x["delay_steps"] is None),
        "false_alarms_per_hour": fa["false_alarms_per_hour"],
        "false_alarm_events": fa["false_alarm_events"],
        "healthy_hours": fa["healthy_hours"],
        "n_windows": int(len(y_true)),
    }
