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

from hexfdi_runtime import SAMPLE_RATE_HZ, alarm_runs
from hexfdi_runtime.alarm import alarm_settings, startup_steps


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
    """Runs of healthy windows (healthy flights and pre-onset parts) that the per-window verdict calls
    faulty, with no alarm rule: ``false_alarm_events`` runs, ``healthy_hours`` of healthy windows
    (h) and ``misclassified_healthy_runs_per_hour`` (runs per healthy hour; None without healthy
    windows). The alarm rule's false alarms are :func:`alarm_rule_metrics`'."""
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
            "misclassified_healthy_runs_per_hour": float(events / hours) if hours > 0 else None}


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
        "misclassified_healthy_runs_per_hour": fa["misclassified_healthy_runs_per_hour"],
        "false_alarm_events": fa["false_alarm_events"],
        "healthy_hours": fa["healthy_hours"],
        "n_windows": int(len(y_true)),
    }


def alarm_startup_steps(alarm) -> int:
    """The alarm rule's start-up hold in samples (steps): ``alarm["startup_s"]`` (s; absent: the
    runtime's :data:`~hexfdi_runtime.alarm.DEFAULT_ALARM`) at the sample rate."""
    return startup_steps(alarm_settings(alarm)["startup_s"], SAMPLE_RATE_HZ)


def latch_alarm(pred: np.ndarray, proba: np.ndarray, step: np.ndarray, k: int, min_probability: float = 0.0,
                startup_steps: int = 0):
    """The alarm rule (:func:`hexfdi_runtime.alarm_runs`, the runtime's own) on one flight's
    windows in time order: the first window that ends a run of ``k`` consecutive windows
    (consecutive steps: a gap restarts the run) naming the same motor, each with probability >=
    ``min_probability``; windows ending before step ``startup_steps`` (the start-up hold) name no
    motor. Returns (index, motor) or (None, 0)."""
    step = np.asarray(step)
    _, i = alarm_runs(pred, proba, k, min_probability, int(np.searchsorted(step, startup_steps)), steps=step)
    return (None, 0) if i < 0 else (i, int(np.asarray(pred)[i]))


def alarm_rule_metrics(y_true, pred, proba, flight, step, k: int, min_probability: float = 0.0,
                       rate_hz: float = SAMPLE_RATE_HZ, startup_steps: int = 0) -> dict:
    """Detection delay and false alarms of the latched alarm rule, per flight.

    A flight's alarm is right when it latches at or after the first faulty window and names the
    flight's motor; an alarm before onset (or on a healthy flight) is a false alarm; false alarms
    per flight hour count at most one per flight (the alarm latches) over the healthy time."""
    y_true, pred, proba, flight, step = map(np.asarray, (y_true, pred, proba, flight, step))
    delays, false_alarms, wrong, missed, n_faulty, healthy_windows = [], 0, 0, 0, 0, 0
    per_flight = []
    for fid in np.unique(flight):
        m = flight == fid
        order = np.argsort(step[m])
        yt, yp, pp, st = y_true[m][order], pred[m][order], proba[m][order], step[m][order]
        faulty = np.flatnonzero(yt > 0)
        onset_i = int(faulty[0]) if len(faulty) else None
        healthy_windows += int(np.sum(yt == 0))
        i, motor = latch_alarm(yp, pp, st, k, min_probability, startup_steps)
        rec = {"flight_id": str(fid), "alarm_step": None if i is None else int(st[i]), "alarm_motor": motor}
        if onset_i is not None:
            n_faulty += 1
        if i is not None and (onset_i is None or i < onset_i):
            false_alarms += 1
            rec["outcome"] = "false_alarm"
        elif onset_i is None:
            rec["outcome"] = "true_negative"
        elif i is None:
            missed += 1
            rec["outcome"] = "missed"
        elif motor != int(yt[onset_i]):
            wrong += 1
            rec["outcome"] = "wrong_motor"
        else:
            delays.append(int(st[i] - st[onset_i]))
            rec["outcome"] = "correct"
            rec["delay_steps"] = delays[-1]
        per_flight.append(rec)
    hours = healthy_windows / rate_hz / 3600.0
    med = float(np.median(delays)) if delays else None
    return {"rule": "consecutive", "k": int(k), "min_probability": float(min_probability),
            "startup_s": startup_steps / rate_hz,
            "detection_delay_steps_median": med,
            "detection_delay_ms_median": None if med is None else 1000.0 * med / rate_hz,
            "detection_delay_steps_q25": float(np.percentile(delays, 25)) if delays else None,
            "detection_delay_steps_q75": float(np.percentile(delays, 75)) if delays else None,
            "false_alarm_flights": false_alarms, "false_alarms_per_hour": false_alarms / hours if hours > 0 else None,
            "healthy_hours": hours, "faulty_flights": n_faulty, "correct_flights": len(delays),
            "wrong_motor_flights": wrong, "missed_flights": missed, "flights": per_flight}
