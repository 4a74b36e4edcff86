"""Scores on the generalization sets (:mod:`pipeline.evaluation.generalization`) and the real logs.

:func:`evaluate_windows` scores one model's window predictions the same way for every set:
balanced accuracy, the alarm rule's per-flight right-motor rate, median detection delay and false
alarms per flight hour; :func:`ood_mean` averages those over the ood sets (the generalize stage's
``ood_mean``, which the headline and the study read); :func:`real_log_false_alarms` runs the
exported runtime over real healthy flights.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd

from hexfdi_runtime.alarm import alarm_settings
from pipeline.evaluation.metrics import (
    SAMPLE_RATE_HZ,
    alarm_rule_metrics,
    alarm_startup_steps,
    balanced_accuracy,
    confusion_matrix,
)


def evaluate_windows(y: np.ndarray, pred: np.ndarray, proba: np.ndarray, flight: np.ndarray, step: np.ndarray,
                     n_classes: int, alarm: Mapping[str, Any]) -> dict:
    """One model on one set's labelled windows: the generalization table's columns."""
    y, pred = np.asarray(y, int), np.asarray(pred, int)
    keep, alarm = y >= 0, alarm_settings(dict(alarm))
    ba = balanced_accuracy(confusion_matrix(y[keep], pred[keep], n_classes)) if keep.any() else None
    rule = alarm_rule_metrics(y[keep], pred[keep], np.asarray(proba)[keep], np.asarray(flight)[keep],
                              np.asarray(step)[keep], k=int(alarm["k"]),
                              min_probability=float(alarm["min_probability"]),
                              startup_steps=alarm_startup_steps(alarm))
    faulty = rule["faulty_flights"]
    return {"balanced_accuracy": ba,
            "right_motor_rate": rule["correct_flights"] / faulty if faulty else None,
            "detection_delay_steps_median": rule["detection_delay_steps_median"],
            "detection_delay_ms_median": rule["detection_delay_ms_median"],
            "false_alarms_per_hour": rule["false_alarms_per_hour"], "false_alarm_flights": rule["false_alarm_flights"],
            "healthy_hours": rule["healthy_hours"], "faulty_flights": faulty, "windows": int(keep.sum())}


OOD_MEAN_KEYS = ("balanced_accuracy", "right_motor_rate", "detection_delay_steps_median", "false_alarms_per_hour")


def ood_mean(scores: Iterable[Mapping[str, Any]], keys: tuple[str, ...] = OOD_MEAN_KEYS) -> dict[str, float | None]:
    """Mean over the ood sets of each of ``keys`` of their :func:`evaluate_windows` scores (one
    mapping per set, one model): a set whose value is None (e.g. no faulty flight, so no
    right-motor rate) is left out of that key's mean; None when no set has a value. Units as the
    scores': balanced accuracy and rate 0..1, delay in 50 Hz steps, false alarms per flight hour."""
    scores = list(scores)
    out: dict[str, float | None] = {}
    for key in keys:
        xs = [s[key] for s in scores if s.get(key) is not None]
        out[key] = float(np.mean(xs)) if xs else None
    return out


def real_log_false_alarms(det, table: pd.DataFrame, meta: pd.DataFrame) -> dict:
    """False alarms of the runtime detector on real flights without failures (every alarm is false).

    Flights of an airframe with another motor count than the detector's are listed as refused."""
    flights, alarms, seconds, refused = [], 0, 0.0, []
    groups = {str(k): g.sort_values("t") for k, g in table.groupby("flight_id", sort=False)}
    for m in meta.to_dict("records"):
        fid = str(m["flight_id"])
        n_motors = m.get("n_motors")
        if n_motors is not None and not pd.isna(n_motors) and int(n_motors) != det.n_motors:
            refused.append({"flight_id": fid, "reason": f"{int(n_motors)} motors, the detector is for {det.n_motors}"})
            continue
        g = groups.get(fid)
        if g is None or len(g) <= det.P:
            continue
        from pipeline.sources.table import SIGNALS

        scan = det.scan_arrays(g[SIGNALS].to_numpy(np.float64), exact_probability=False)
        dur = (len(g) - det.P) / SAMPLE_RATE_HZ
        seconds += dur
        alarms += int(scan.alarm)
        flights.append({"flight_id": fid, "airborne_s": dur, "alarm": bool(scan.alarm),
                        "alarm_motor": scan.alarm_motor,
                        "alarm_t_s": float(g["t"].iloc[scan.alarm_step]) if scan.alarm else None})
    hours = seconds / 3600.0
    return {"flights": flights, "refused": refused, "false_alarm_flights": alarms, "airborne_hours": hours,
            "false_alarms_per_hour": alarms / hours if hours > 0 else None}
