"""``hexfdi score``: stream recorded flights (PX4 ULog or the simulator's CSV) through the exported
detector and report a verdict per flight.

Per flight: healthy, or motor i with the alarm time (seconds since the log start, the flight
table's ``t``); with labels, the true motor, the onset, the delay (alarm time - onset, s and 50 Hz
steps) and the outcome: ``correct`` (alarm for the right motor at or after onset), ``wrong_motor``,
``false_alarm`` (alarm before onset, or on a healthy flight), ``missed`` (fault, no alarm),
``true_negative`` (healthy, no alarm), ``unlabelled``. Only the flight table's rows are scored:
for ULog the reader keeps the airborne part (``ingest.ulog.airborne_only``).

Flights are read as ``hexfdi ingest`` reads them (:func:`pipeline.prep.ingest.ingest_checked`), so the
validate stage's suite judges each one before it is scored. Status per flight: ``scored``;
``quarantined`` (the suite failed it: the report carries the suite's reason, and the flight is not
scored); ``refused`` (the detector is for another motor count); ``error`` (the file could not be
read as a flight, e.g. missing columns or ``t`` not strictly increasing, with the reason).
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd

from hexfdi_runtime import SAMPLE_RATE_HZ, Detector
from pipeline.prep.ingest import ingest_checked
from pipeline.sources.table import SIGNALS, finite_or_none

FIELDS = ["file", "flight_id", "status", "verdict", "alarm_motor", "alarm_t_s", "alarm_probability", "true_motor",
          "onset_s", "delay_s", "delay_steps", "outcome", "windows", "duration_s", "error"]


def default_workers() -> int:
    """Processes for a long flight: the machine's CPUs, at most 4."""
    return max(1, min(os.cpu_count() or 1, 4))


def score_flight(det: Detector, rows: pd.DataFrame, meta: Mapping[str, Any], workers: int = 1) -> dict:
    """Verdict of one flight's rows (sorted by t) with the detector's alarm rule; a long flight is
    split between ``workers`` processes (the verdict does not depend on it)."""
    rows = rows.sort_values("t")
    t = rows["t"].to_numpy(dtype=float)
    signals = rows[SIGNALS].to_numpy(dtype=np.float64)
    out = {"file": str(meta.get("file", "")), "flight_id": str(meta.get("flight_id", "")), "status": "scored",
           "windows": max(len(t) - det.P, 0), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0, "error": ""}
    n_motors = finite_or_none(meta.get("n_motors"))
    if n_motors is not None and int(n_motors) != det.n_motors:
        return {**out, "status": "refused", "windows": 0,
                "error": f"the detector is for {det.n_motors} motors ({det.airframe}); this log's airframe has "
                         f"{int(n_motors)}"}
    bad = ~np.isfinite(signals).all(axis=1)
    if bad.any():
        return {**out, "status": "error", "error": f"{int(bad.sum())} rows with NaN/inf rates (first at "
                                                   f"t={t[np.argmax(bad)]:.2f} s)"}
    scan = det.scan_arrays(signals, exact_probability=False, workers=workers)
    if scan.alarm:
        out.update(verdict=f"motor {scan.alarm_motor}", alarm_motor=int(scan.alarm_motor),
                   alarm_t_s=float(t[scan.alarm_step]),
                   alarm_probability=float(scan.probability[scan.alarm_step - det.P]))
    else:
        out.update(verdict="healthy", alarm_motor=0, alarm_t_s=None, alarm_probability=None)
    true_motor = finite_or_none(meta.get("fault_motor"))
    onset = finite_or_none(meta.get("fault_onset_s"))
    out.update(true_motor=None if true_motor is None or true_motor < 0 else int(true_motor), onset_s=onset,
               delay_s=None, delay_steps=None)
    alarm_t = out["alarm_t_s"]
    if out["true_motor"] is None:
        out["outcome"] = "unlabelled"
    elif out["true_motor"] == 0:
        out["outcome"] = "false_alarm" if alarm_t is not None else "true_negative"
    elif alarm_t is None:
        out["outcome"] = "missed"
    elif onset is not None and alarm_t < onset - 1e-9:
        out["outcome"] = "false_alarm"
    else:
        out["outcome"] = "correct" if out["alarm_motor"] == out["true_motor"] else "wrong_motor"
        if onset is not None:
            out["delay_s"] = alarm_t - onset
            out["delay_steps"] = int(round((alarm_t - onset) * SAMPLE_RATE_HZ))
    return out


def summarize(results: list[dict]) -> dict:
    scored = [r for r in results if r["status"] == "scored"]
    delays = [r["delay_steps"] for r in scored if r.get("outcome") == "correct" and r.get("delay_steps") is not None]
    count = lambda o: sum(1 for r in scored if r.get("outcome") == o)
    return {"flights": len(results), "scored": len(scored), "not_scored": len(results) - len(scored),
            "quarantined": sum(1 for r in results if r["status"] == "quarantined"),
            "correct": count("correct"), "wrong_motor": count("wrong_motor"), "missed": count("missed"),
            "false_alarms": count("false_alarm"), "true_negatives": count("true_negative"),
            "unlabelled": count("unlabelled"),
            "median_delay_steps": float(np.median(delays)) if delays else None,
            "median_delay_s": float(np.median(delays)) / SAMPLE_RATE_HZ if delays else None,
            "flight_hours": sum(r["duration_s"] for r in scored) / 3600.0}


def score_paths(model: str | Path, paths: Iterable[str | Path], labels: pd.DataFrame | None = None,
                params: Mapping[str, Any] | None = None, workers: int | None = None,
                validate: Any = None) -> dict:
    """Score every flight in ``paths`` that passes the validation suite; unreadable files and
    quarantined flights are listed with their reason. ``params``: the ingest block; ``validate``:
    the validate block or a :class:`~pipeline.prep.validation.ValidationConfig` (None: defaults);
    ``workers``: processes per long flight (default :func:`default_workers`)."""
    det = Detector.load(model, streaming=False)
    workers = default_workers() if workers is None else int(workers)
    t0 = time.perf_counter()
    res = ingest_checked(paths, params, labels, validate=validate)
    results = [{**{k: None for k in FIELDS}, "file": q["file"], "flight_id": q.get("flight_id", ""),
                "status": "quarantined" if q.get("stage") == "validate" else "error",
                "error": q["reason"], "windows": 0, "duration_s": 0.0} for q in res.quarantine]
    groups = {str(k): g for k, g in res.table.groupby("flight_id", sort=False)}
    for m in res.meta.to_dict("records"):
        rows = groups.get(str(m["flight_id"]))
        if rows is None or len(rows) < det.P + 1:
            results.append({**{k: None for k in FIELDS}, "file": str(m.get("file", "")), "flight_id": str(m["flight_id"]),
                            "status": "error", "error": f"fewer than {det.P + 1} samples", "windows": 0,
                            "duration_s": 0.0})
            continue
        results.append({**{k: None for k in FIELDS}, **score_flight(det, rows, m, workers)})
    return {"model": str(model), "airframe": det.airframe, "n_motors": det.n_motors,
            "alarm_rule": det.alarm_config, "seconds": time.perf_counter() - t0,
            "flights": sorted(results, key=lambda r: (r["file"], r["flight_id"])),
            "warnings": res.warnings, "summary": summarize(results)}


def to_csv(report: dict) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in report["flights"]:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in FIELDS})
    return buf.getvalue()


def to_json(report: dict) -> str:
    from pipeline.common.io import _clean

    return json.dumps(_clean(report), indent=2, sort_keys=True) + "\n"
