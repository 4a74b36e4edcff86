"""The soak, condition by condition: which healthy flights are scored (:func:`healthy_conditions`),
the shipped detector and every baseline on them (:func:`score_conditions`), the rule variants of
params ``soak.rule_variants`` (:func:`rule_variants`) and the case the report's figure shows
(:func:`worst_case`). The stage ``soak`` reads the inputs and writes what these return; the
counting itself is :mod:`pipeline.soak.scoring`'s.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

from pipeline.common.errors import ParamError
from pipeline.prep.windowing import Context, Normalizer, make_windows
from pipeline.soak.scoring import SIM, score_runtime, score_windows, totals
from pipeline.sources.table import RATES, SETPOINTS, SIGNALS

MODEL = "lstm_rf"
"""The shipped detector's name in the report (the baselines go by their file names)."""

REAL = "real_logs"
"""The condition of the real healthy logs."""


def healthy_conditions(simulated: tuple[pd.DataFrame, pd.DataFrame], test_sets: Mapping[str, dict] | None = None,
                       real: tuple[pd.DataFrame, pd.DataFrame] | None = None,
                       n_motors: int | None = None) -> dict[str, tuple[pd.DataFrame, pd.DataFrame]]:
    """{condition: (flight table, metadata)} of healthy flights, in the report's order: :data:`SIM`
    (the soak's own flights, ``simulated``), then the healthy flights (``fault_motor`` 0) of each set
    of ``test_sets`` ({name: {"table", "meta", ...}}, :func:`pipeline.evaluation.generalization.load_test_sets`),
    then :data:`REAL`: the flights of ``real`` (an ingested table and metadata) with ``n_motors``
    motors, when there are any."""
    out = {SIM: simulated}
    for name, t in (test_sets or {}).items():
        meta = t["meta"][t["meta"]["fault_motor"] == 0]
        out[name] = (t["table"][t["table"]["flight_id"].isin(meta["flight_id"])], meta)
    if real is not None:
        table, meta = real
        meta = meta[pd.to_numeric(meta["n_motors"], errors="coerce") == n_motors]
        if len(meta):
            out[REAL] = (table[table["flight_id"].isin(meta["flight_id"])], meta)
    return out


def rule_variants(v) -> list[tuple[int, float]]:
    """params ``soak.rule_variants``: [[k, min_probability], ...], k >= 1, probability in [0, 1]."""
    out = []
    for item in v or []:
        if not (isinstance(item, (list, tuple)) and len(item) == 2 and float(item[0]) == int(item[0]) >= 1
                and 0.0 <= float(item[1]) <= 1.0):
            raise ParamError("soak.rule_variants",
                             f"each entry must be [k >= 1, min_probability in [0, 1]], got {item!r}")
        out.append((int(item[0]), float(item[1])))
    return out


def _predict(name: str, model, Xn: np.ndarray, n: int):
    """(name, the model's classes for the windows Xn or None, seconds, the exception or None)."""
    t0 = time.perf_counter()
    try:
        pred = np.asarray(model.predict(Xn)).astype(int) if n else np.zeros(0, int)
        return name, pred, time.perf_counter() - t0, None
    except Exception as exc:
        return name, None, time.perf_counter() - t0, exc


@dataclass
class SoakScores:
    """What :func:`score_conditions` returns."""

    report: dict
    """reports/soak.json without ``rule_tradeoff`` and ``worst_case``: ``alarm`` (params ``alarm`` with
    the detector's own rule), ``confidence``, ``conditions`` ({condition: flights, hours}) and ``models``
    ({model: {"conditions": {condition: scores}, "all": totals}, or {"error": ...} for a failed baseline})."""
    shipped_scans: list = field(default_factory=list)
    """The detector's scans of every scored healthy flight at its shipped probability floor
    (``healthy_scans`` of :func:`pipeline.soak.scoring.rule_tradeoff`)."""
    seconds: dict = field(default_factory=dict)
    """{model: scoring time, s} (the stage prints it; not in the report)."""


def score_conditions(det, baselines: Mapping[str, Any], data: Mapping[str, tuple[pd.DataFrame, pd.DataFrame]],
                     norm: Normalizer, P: int, ctx: Context, alarm: Mapping[str, Any], mission: Mapping[str, Any],
                     confidence: float, workers: int = 1,
                     progress: Callable[[str, dict], None] | None = None) -> SoakScores:
    """The detector ``det`` (the exported runtime, its alarm rule as shipped;
    :func:`pipeline.soak.scoring.score_runtime`) and each baseline of ``baselines`` ({name: fitted
    model}; its per-window verdicts on the windows of P + 1 steps, normalised by ``norm``, with the
    flight context ``ctx``, under the rule's ``alarm["k"]``: :func:`pipeline.soak.scoring.score_windows`)
    on each healthy condition of ``data`` (:func:`healthy_conditions`). ``mission``: params
    ``simulate.mission`` (the flight phases); ``confidence``: of the Poisson upper bounds.

    ``workers``: the detector scans its flights in that many forked processes
    (:func:`pipeline.soak.scoring.scan_flights`) and the baselines predict in that many threads (numpy,
    BLAS and tree code release the GIL); results are taken in the models' order, so the report does
    not depend on it. A baseline that raises is reported as failed, the others go on. ``progress``:
    called with (condition, the detector's scores there) after each condition."""
    report = {"alarm": {**alarm, "k": int(det.alarm_config["k"]),
                        "min_probability": float(det.alarm_config["min_probability"]),
                        "startup_s": float(det.alarm_config["startup_s"])},
              "confidence": confidence, "conditions": {}, "models": {MODEL: {"conditions": {}}}}
    for name in baselines:
        report["models"][name] = {"conditions": {}}
    out = SoakScores(report, [], {MODEL: 0.0, **{name: 0.0 for name in baselines}})
    seconds = out.seconds
    # the pool's threads sit idle while score_runtime forks (a fork copies only the calling thread)
    pool = ThreadPoolExecutor(max_workers=workers)
    try:
        for cond, (table, meta) in data.items():
            t0 = time.perf_counter()
            r = score_runtime(det, table, meta, cond, mission, confidence, keep=out.shipped_scans, workers=workers)
            seconds[MODEL] += time.perf_counter() - t0
            report["models"][MODEL]["conditions"][cond] = r
            report["conditions"][cond] = {"flights": r["flights"], "hours": r["hours"]}
            ids = [f for f in meta["flight_id"].astype(str) if f not in set(r["refused"])]
            w = make_windows(table, ids, P, ctx)
            Xn = norm.transform(w.X) if len(w) else w.X
            live = [(name, model) for name, model in baselines.items() if "error" not in report["models"][name]]
            for name, pred, took, exc in pool.map(lambda nm: _predict(*nm, Xn, len(w)), live):
                seconds[name] += took
                if exc is not None:
                    report["models"][name] = {"error": f"{type(exc).__name__}: {exc}"}
                    continue
                report["models"][name]["conditions"][cond] = score_windows(
                    pred, w.flight, w.step, w.t, meta, cond, mission, int(alarm["k"]), confidence,
                    det.startup_steps)
            if progress is not None:
                progress(cond, r)
    finally:
        pool.shutdown()
    for per in report["models"].values():
        if "error" not in per:
            per["all"] = totals(per["conditions"], confidence)
    return out


def worst_case(det, report: Mapping[str, Any], data: Mapping[str, tuple[pd.DataFrame, pd.DataFrame]]) -> dict | None:
    """The detector's first false alarm of ``report`` (else the end of its longest run) with the
    flight's signals of ``data``: the case of :func:`pipeline.reports.figures.soak_figure` (t, s;
    rates and setpoints, rad/s; the windows' end times, classes and runs; the rule's k; the time
    marked, s; a title). None when no flight was scored."""
    det_report = report["models"][MODEL]["conditions"]
    where = next(((c, e) for c, r in det_report.items() for e in r["events"]), None)
    if where is None:
        c = max(det_report, key=lambda c: det_report[c]["longest_run"], default=None)
        if c is None or det_report[c].get("longest_at") is None:
            return None
        where = (c, {**det_report[c]["longest_at"], "longest": det_report[c]["longest_run"]})
    cond, e = where
    table = data[cond][0]
    g = table[table["flight_id"].astype(str) == e["flight_id"]].sort_values("t")
    scan = det.scan_arrays(g[SIGNALS].to_numpy(np.float64), exact_probability=False)
    t = g["t"].to_numpy()
    what = (f"false alarm, motor {e['motor']} named at t = {e['t_s']:.2f} s" if "motor" in e else
            f"no false alarm; longest run {e['longest']} of k {det.alarm_config['k']} ends at t = {e['t_s']:.2f} s")
    return {"t": t, "rates": g[RATES].to_numpy(), "setpoints": g[SETPOINTS].to_numpy(), "t_windows": t[det.P:],
            "cls": scan.cls, "run": scan.run, "k": int(det.alarm_config["k"]), "t_mark_s": float(e["t_s"]),
            "title": f"soak, {cond}, {e['flight_id']}: {what}"}
