"""The soak test: hours of healthy flight on which every alarm is false.

A detector that raises a false alarm once every few hours gets switched off, and a test split of
a few healthy minutes cannot tell 0.1 false alarms per hour from 30. The soak flies many long
healthy flights (held-out seed, params ``soak``), adds every real healthy log of the detector's
motor count and the healthy flights of each ood set, and counts, per model and condition:

- flight hours (airborne, the windows' time) and **alarm events**: every time a run of windows
  naming one motor reaches the alarm rule's ``k`` (params ``alarm``). Unlike the latched alarm of
  the test metrics (at most one per flight), a long flight can hold several events;
- false alarms per hour and its one-sided Poisson upper confidence bound (:func:`poisson_upper`),
  the figure that says what "0 false alarms in 2 hours" is worth;
- the longest run of windows naming one motor: the margin to ``k`` (a detector at k - 1 on a
  healthy flight is one window from a false alarm);
- every false alarm: flight, time, motor named, manoeuvre (the mission) and flight phase.

The detector is the exported runtime (:class:`hexfdi_runtime.Detector`, the alarm rule as
shipped); the baselines give per-window verdicts under the same rule (probability 1). All
functions here are pure: data in, data out.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import pandas as pd

from hexfdi_runtime import alarm_runs
from pipeline.common.params import require
from pipeline.evaluation.metrics import SAMPLE_RATE_HZ
from pipeline.sources.table import SIGNALS

SIM = "simulated"
"""The condition of the soak's own simulated flights."""


def poisson_upper(count: int, confidence: float = 0.95) -> float:
    """One-sided upper confidence bound on a Poisson mean after observing ``count`` events: the
    mean whose chance of giving ``count`` or fewer events is ``1 - confidence``, i.e.
    ``chi2.ppf(confidence, 2 (count + 1)) / 2`` (for 0 events at 95 %: -ln 0.05 = 2.996). Divide
    by the hours for a rate per hour."""
    from scipy.stats import chi2

    if count < 0 or int(count) != count:
        raise ValueError(f"count must be a whole number >= 0, got {count}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return float(chi2.ppf(confidence, 2 * (int(count) + 1)) / 2.0)


def run_events(run: np.ndarray, k: int) -> tuple[np.ndarray, int]:
    """(window indices where a run of windows naming one motor reaches ``k`` -- one per event --,
    the longest run), from the runs (n,) of :func:`hexfdi_runtime.alarm_runs` (or a
    :class:`hexfdi_runtime.Scan`'s ``run``)."""
    run = np.asarray(run)
    return np.flatnonzero(run == k), int(run.max()) if len(run) else 0


def alarm_events(cls: np.ndarray, prob: np.ndarray, k: int, min_probability: float,
                 first_window: int = 0, steps: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """:func:`run_events` of windows in time order: cls (n,) their classes, prob (n,) their
    probabilities; windows before ``first_window`` are in the alarm's start-up hold; ``steps``
    (n,): the steps they end at, when a gap may restart the run."""
    if len(cls) == 0:
        return np.zeros(0, np.intp), 0
    return run_events(alarm_runs(cls, prob, k, min_probability, first_window, steps)[0], k)


def flight_events(pred: np.ndarray, prob: np.ndarray, flight: np.ndarray, step: np.ndarray, k: int,
                  min_probability: float, startup_steps: int = 0) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    """:func:`alarm_events` flight by flight over windows in any order (a run never continues
    from one flight into the next, nor over a gap in a flight's steps; windows ending before step
    ``startup_steps`` are in the start-up hold): per flight (id, its windows' positions in the inputs in step order, the event windows'
    positions in the inputs, the longest run)."""
    flight, step = np.asarray(flight), np.asarray(step)
    pred, prob = np.asarray(pred), np.asarray(prob)
    order = np.lexsort((step, flight))
    cuts = np.flatnonzero(flight[order][1:] != flight[order][:-1]) + 1
    out = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(order)]):
        if b > a:
            idx = order[a:b]
            ev, longest = alarm_events(pred[idx], prob[idx], k, min_probability,
                                       int(np.searchsorted(step[idx], startup_steps)), step[idx])
            out.append((str(flight[idx[0]]), idx, idx[ev], longest))
    return out


def _event(condition: str, flight_id: str, t_s: float, motor: int, meta: Mapping[str, Any],
           mission: Mapping[str, Any]) -> dict:
    """One false alarm as the report lists it."""
    from pipeline.sim.pilot import manoeuvre_at

    plan = meta.get("manoeuvres")
    return {"condition": condition, "flight_id": flight_id, "t_s": round(t_s, 3), "motor": int(motor),
            "mission": str(meta.get("mission") or "unknown"),
            "manoeuvre": manoeuvre_at(plan, t_s) if isinstance(plan, str) else "",
            "phase": flight_phase(t_s, meta, mission)}


def flight_phase(t_s: float, meta: Mapping[str, Any], mission: Mapping[str, Any]) -> str:
    """``take-off`` (from lift-off until the climb and the settling hover are over), ``landing``
    (from the manifest's ``land_s`` on), ``mission``, or ``airborne`` for a flight without a known
    lift-off (a real log)."""
    liftoff = meta.get("liftoff_s")
    if liftoff is None or not np.isfinite(float(liftoff)):
        return "airborne"
    land = meta.get("land_s")
    if land is not None and np.isfinite(float(land)) and t_s >= float(land):
        return "landing"
    climb_s = float(meta.get("altitude_m") or 0.0) / max(float(require(mission, "takeoff_speed_ms", "simulate.mission")),
                                                         1e-6)
    settle_s = float(require(mission, "hover_settle_s", "simulate.mission"))
    return "take-off" if t_s < float(liftoff) + climb_s + settle_s else "mission"


MAX_EVENTS = 50
"""False alarms listed per model and condition (all are counted): a weak baseline raises hundreds."""


def summarize(events: list[dict], hours: float, longest: int, flights: int, k: int, confidence: float) -> dict:
    """One model on one condition: the soak table's numbers; the first :data:`MAX_EVENTS` events."""
    n = len(events)
    ub = poisson_upper(n, confidence)
    return {"flights": flights, "hours": hours, "false_alarms": n,
            "false_alarms_per_hour": n / hours if hours > 0 else None,
            "false_alarms_per_hour_upper": ub / hours if hours > 0 else None,
            "longest_run": longest, "margin_to_k": int(k) - longest, "events": events[:MAX_EVENTS],
            "events_listed": min(n, MAX_EVENTS)}


_SCAN_JOB: tuple | None = None          # (detector, sequences, exact) for the forked children of scan_flights
MIN_FORKED_SAMPLES = 100_000            # fewer samples (33 min of flight) are scanned in this process: a fork
                                        # and its pool cost more than they save


def _scan_one(i: int):
    from threadpoolctl import threadpool_limits

    det, sequences, exact = _SCAN_JOB
    with threadpool_limits(1):          # one BLAS thread per process: the processes fill the cores
        return det.scan_arrays(sequences[i], exact_probability=exact)


def scan_flights(det, sequences: list[np.ndarray], workers: int = 1, exact_probability: bool = False) -> list:
    """``[det.scan_arrays(s, exact_probability) for s in sequences]`` (each (n, 6) raw
    samples, one flight), in ``workers`` forked processes when there are more flights than one and
    :data:`MIN_FORKED_SAMPLES` samples or more
    (POSIX; the children inherit the loaded detector and the samples, nothing is pickled but the
    scans coming back). Each scan is a pure function of its flight: the list is the same for any
    ``workers``. Not to be called while other threads of this process are busy (a fork copies
    only the calling thread)."""
    import multiprocessing
    import os

    global _SCAN_JOB
    if workers <= 1 or sum(len(s) for s in sequences) < MIN_FORKED_SAMPLES or len(sequences) < 2 \
            or not hasattr(os, "fork") or "fork" not in multiprocessing.get_all_start_methods():
        return [det.scan_arrays(s, exact_probability=exact_probability) for s in sequences]
    _SCAN_JOB = (det, sequences, exact_probability)
    try:
        with multiprocessing.get_context("fork").Pool(min(int(workers), len(sequences))) as pool:
            return pool.map(_scan_one, range(len(sequences)), chunksize=1)
    finally:
        _SCAN_JOB = None


def score_runtime(det, table: pd.DataFrame, meta: pd.DataFrame, condition: str,
                  mission: Mapping[str, Any], confidence: float, keep: list | None = None,
                  workers: int = 1) -> dict:
    """The exported runtime, flight by flight (each flight's context from its first row), on
    healthy flights. Flights of another motor count are left out (``refused``). ``keep``: a list
    that receives each scored flight's :class:`~hexfdi_runtime.Scan` (for :func:`rule_tradeoff`
    at the shipped probability floor, which then need not scan these hours again). ``workers``:
    the flights are scanned in that many processes (:func:`scan_flights`)."""
    k = int(det.alarm_config["k"])
    groups = {str(f): g.sort_values("t") for f, g in table.groupby("flight_id", sort=False)}
    events, windows, longest, flights, refused, longest_at = [], 0, 0, 0, [], None
    scored = []
    for m in meta.to_dict("records"):
        fid = str(m["flight_id"])
        n_motors = m.get("n_motors")
        if n_motors is not None and not pd.isna(n_motors) and int(n_motors) != det.n_motors:
            refused.append(fid)
            continue
        g = groups.get(fid)
        if g is None or len(g) <= det.P:
            continue
        scored.append((fid, m, g))
    scans = scan_flights(det, [g[SIGNALS].to_numpy(np.float64) for _, _, g in scored], workers)
    for (fid, m, g), scan in zip(scored, scans):
        if keep is not None:
            keep.append(scan)
        ev, run = run_events(scan.run, k)         # the runs of the detector's own alarm rule
        t = g["t"].to_numpy()
        flights += 1
        windows += len(scan.cls)
        if run > longest or longest_at is None:
            j = int(np.argmax(scan.run)) if len(scan.run) else 0
            longest, longest_at = run, {"flight_id": fid, "t_s": round(float(t[min(det.P + j, len(t) - 1)]), 3)}
        events += [_event(condition, fid, float(t[det.P + j]), scan.cls[j], m, mission) for j in ev]
    out = summarize(events, windows / SAMPLE_RATE_HZ / 3600.0, longest, flights, k, confidence)
    out["refused"] = refused
    out["longest_at"] = longest_at   # where the longest run ends: the case to look at when there is no event
    return out


def score_windows(pred: np.ndarray, flight: np.ndarray, step: np.ndarray, t_s: np.ndarray, meta: pd.DataFrame,
                  condition: str, mission: Mapping[str, Any], k: int, confidence: float,
                  startup_steps: int = 0) -> dict:
    """A baseline's per-window verdicts ``pred`` (n,) on healthy windows (flight ids, steps and
    end times t_s, s) under the alarm rule (every verdict counts with probability 1; the same
    start-up hold of ``startup_steps``)."""
    pred, t_s = np.asarray(pred), np.asarray(t_s)
    rows = {str(r["flight_id"]): r for r in meta.to_dict("records")}
    per_flight = flight_events(pred, np.ones(len(pred)), flight, step, k, 0.0, startup_steps)
    events = [_event(condition, fid, float(t_s[j]), pred[j], rows.get(fid, {}), mission)
              for fid, _, ev, _ in per_flight for j in ev]
    longest = max((run for *_, run in per_flight), default=0)
    return summarize(events, len(pred) / SAMPLE_RATE_HZ / 3600.0, longest, len(per_flight), k, confidence)


def totals(conditions: Mapping[str, Mapping[str, Any]], confidence: float) -> dict:
    """One model over every condition: hours, events, rate and its bound, the longest run."""
    hours = sum(c["hours"] for c in conditions.values())
    n = sum(c["false_alarms"] for c in conditions.values())
    longest = max((c["longest_run"] for c in conditions.values()), default=0)
    ub = poisson_upper(n, confidence)
    return {"hours": hours, "false_alarms": n, "false_alarms_per_hour": n / hours if hours > 0 else None,
            "false_alarms_per_hour_upper": ub / hours if hours > 0 else None, "longest_run": longest}


def _scans(det, table: pd.DataFrame, workers: int = 1) -> list[tuple]:
    """(scan, the flight's rows in time order) of every flight of ``table`` longer than a window."""
    flights = [g for _, g in ((f, g.sort_values("t")) for f, g in table.groupby("flight_id", sort=False)) if len(g) > det.P]
    scans = scan_flights(det, [g[SIGNALS].to_numpy(np.float64) for g in flights], workers)
    return list(zip(scans, flights))


def rule_tradeoff(load, variants, healthy: Mapping[str, tuple], faulty: Mapping[str, pd.DataFrame],
                  rate_hz: float = SAMPLE_RATE_HZ, healthy_scans: Mapping[float, list] | None = None,
                  workers: int = 1) -> list[dict]:
    """The alarm rule's trade-off: for each (k, min_probability) of ``variants``, the detector
    ``load(alarm)`` (the exported runtime with that rule, the file's start-up hold) on the healthy
    flights ``healthy`` ({condition: (table, meta)}: alarm events, hours) and on the flights of
    ``faulty`` ({set: flight table with labels}): the latched rule's outcomes there
    (:func:`pipeline.evaluation.metrics.alarm_rule_metrics`: faulty flights named right, false alarms before
    onset or on its healthy flights, the median delay after onset, ms). One scan per flight and
    probability floor; the k of a floor share it. ``healthy_scans`` ({floor: scans}): the healthy
    flights already scanned at that floor (:func:`score_runtime`'s ``keep``), used instead of
    scanning ``healthy`` again (the scans of a floor are the same whoever made them); ``workers``
    processes scan (:func:`scan_flights`)."""
    from pipeline.evaluation.metrics import alarm_rule_metrics

    out = []
    for p in sorted({float(p) for _, p in variants}):
        det = load({"min_probability": p})
        scans_h = (healthy_scans or {}).get(p)
        if scans_h is None:
            scans_h = [sc for table, _ in healthy.values() for sc, _ in _scans(det, table, workers)]
        scans_f = [(sc, g, name) for name, table in faulty.items() for sc, g in _scans(det, table, workers)]
        # the faulty sets' windows as the evaluation sees them: window j of a flight ends at step P + j;
        # the sets share flight ids (one seed), so a window's flight is "<set>/<flight_id>"
        cat = lambda f: np.concatenate([f(sc, g, name) for sc, g, name in scans_f]) if scans_f else np.zeros(0)
        y = cat(lambda sc, g, name: g["label"].to_numpy()[det.P:])
        cls, prob = cat(lambda sc, g, name: sc.cls), cat(lambda sc, g, name: sc.probability)
        flight = cat(lambda sc, g, name: name + "/" + g["flight_id"].to_numpy(str)[det.P:])
        step = cat(lambda sc, g, name: det.P + np.arange(len(sc.cls)))
        first = det.startup_steps - det.P
        hours = sum(s.n_samples for s in scans_h) / rate_hz / 3600.0
        for k in sorted({int(k) for k, q in variants if float(q) == p}):
            events = sum(len(run_events(alarm_runs(s.cls, s.probability, k, p, first)[0], k)[0]) for s in scans_h)
            rule = alarm_rule_metrics(y, cls, prob, flight, step, k, p, rate_hz=rate_hz,
                                      startup_steps=det.startup_steps)
            out.append({"k": k, "min_probability": p, "healthy_hours": hours, "healthy_false_alarms": events,
                        "faulty_flights": rule["faulty_flights"], "right_motor_flights": rule["correct_flights"],
                        "false_alarms_test_sets": rule["false_alarm_flights"],
                        "median_delay_ms": rule["detection_delay_ms_median"]})
    return sorted(out, key=lambda r: (r["k"], r["min_probability"]))


def table_md(report: Mapping[str, Any]) -> str:
    """reports/soak.md: per model and condition, false alarms / hours, the upper bound and the margin."""
    conds = list(report["conditions"])
    k, conf = report["alarm"]["k"], report["confidence"]
    lines = [f"## Soak: false alarms on healthy flight (alarm rule k = {k}; upper bound: one-sided "
             f"{100 * conf:.0f} % Poisson, per hour; longest run of windows naming one motor)", "",
             "| model | " + " | ".join(conds) + " | all |", "|---" * (len(conds) + 2) + "|"]

    def cell(c):
        if not c or c.get("hours") is None:
            return "n/a"
        if not c["hours"]:
            return "0 h"
        return (f"{c['false_alarms']} in {c['hours']:.2f} h (<= {c['false_alarms_per_hour_upper']:.2f}/h), "
                f"run {c['longest_run']}")

    for model, per in report["models"].items():
        if "error" in per:
            lines.append(f"| {model} | failed: {per['error']} |")
            continue
        lines.append(f"| {model} | " + " | ".join(cell(per["conditions"].get(c)) for c in conds)
                     + f" | {cell(per['all'])} |")
    det = report["models"].get("lstm_rf", {})
    evs = [e for c in det.get("conditions", {}).values() for e in c["events"]]
    if report.get("rule_tradeoff"):
        a = report["alarm"]
        lines += ["", f"The alarm rule's trade-off (lstm_rf, params `soak.rule_variants`; shipped: k = {a['k']}, "
                      f"min_probability {a['min_probability']}): alarm events on every healthy condition above, and "
                      "the test sets' faulty flights (data/test_sets: the fresh in-distribution set and the ood sets)", "",
                  "| k | min_probability | healthy false alarms (h) | faulty flights named right | false alarms, test "
                  "sets | median delay (ms) |", "|---|---|---|---|---|---|"]
        for r in report["rule_tradeoff"]:
            d = "-" if r["median_delay_ms"] is None else f"{r['median_delay_ms']:.0f}"
            lines.append(f"| {r['k']} | {r['min_probability']} | {r['healthy_false_alarms']} "
                         f"({r['healthy_hours']:.2f} h) | {r['right_motor_flights']} of {r['faulty_flights']} | "
                         f"{r['false_alarms_test_sets']} | {d} |")
    lines += ["", f"Conditions: " + "; ".join(f"**{c}**: {v['flights']} flights, {v['hours']:.2f} h"
                                             for c, v in report["conditions"].items()), ""]
    if evs:
        lines += ["lstm_rf false alarms:", "", "| condition | flight | t (s) | motor | mission | manoeuvre | phase |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {e['condition']} | {e['flight_id']} | {e['t_s']:.2f} | {e['motor']} | {e['mission']} | "
                  f"{e.get('manoeuvre') or '-'} | {e['phase']} |" for e in evs[:50]]
        if len(evs) > 50:
            lines.append(f"\n... and {len(evs) - 50} more (reports/soak.json).")
    else:
        lines.append("lstm_rf: no false alarm.")
    return "\n".join(lines) + "\n"
