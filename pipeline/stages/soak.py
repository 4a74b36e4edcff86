"""DVC stage ``soak``: the shipped detector and every baseline on hours of healthy flight.

Conditions (every alarm on them is false): ``simulated``, the soak's own long healthy flights
(stage simulate_soak, params ``soak``); each ood set's healthy flights (data/test_sets, when
``soak.ood_sets``); the real healthy logs of ``generalize.real_logs`` of the detector's motor
count (when ``soak.real_logs``). The detector is the exported runtime with its alarm rule as
shipped; the baselines' per-window verdicts go through the same rule (params ``alarm``).
Writes reports/soak.json, reports/soak.md and reports/soak_worst.png (:mod:`pipeline.soak.scoring`).
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import joblib
import numpy as np
import pandas as pd

from pipeline.common.errors import ParamError
from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.evaluation.alarm import alarm_block
from pipeline.evaluation.generalization import GENERALIZE_KEYS, load_test_sets
from pipeline.prep.windowing import Context, Normalizer, make_windows
from pipeline.reports.figures import soak_figure
from pipeline.soak.flights import SOAK_KEYS
from pipeline.soak.scoring import SIM, rule_tradeoff, score_runtime, score_windows, table_md, totals
from pipeline.sources.table import RATES, SETPOINTS, SIGNALS

DETECTOR, NORM, BASELINES = "models/detector.npz", "data/processed/norm.json", "models/baselines"
SOAK_FLIGHTS, TEST_SETS = "data/soak", "data/test_sets"
REPORT, TABLE, FIGURE = "reports/soak.json", "reports/soak.md", "reports/soak_worst.png"
MODEL = "lstm_rf"


def _conditions(params: dict, s: dict, det, test_sets: dict) -> dict[str, tuple[pd.DataFrame, pd.DataFrame]]:
    """{condition: (flight table, metadata)} of healthy flights (``test_sets``: data/test_sets)."""
    out = {SIM: (pd.read_parquet(f"{SOAK_FLIGHTS}/flights.parquet"),
                 pd.read_parquet(f"{SOAK_FLIGHTS}/flights_meta.parquet"))}
    if require(s, "ood_sets", "soak"):
        for name, t in test_sets.items():
            meta = t["meta"][t["meta"]["fault_motor"] == 0]
            out[name] = (t["table"][t["table"]["flight_id"].isin(meta["flight_id"])], meta)
    real_dir = require(check_keys(block(params, "generalize"), GENERALIZE_KEYS, "generalize"), "real_logs", "generalize")
    if require(s, "real_logs", "soak") and real_dir:
        from pipeline.prep.ingest import ingest_paths

        res = ingest_paths([real_dir], block(params, "ingest"))
        meta = res.meta[pd.to_numeric(res.meta["n_motors"], errors="coerce") == det.n_motors]
        if len(meta):
            out["real_logs"] = (res.table[res.table["flight_id"].isin(meta["flight_id"])], meta)
    return out


def _predict(name: str, model, Xn: np.ndarray, n: int):
    """(name, the model's classes for the windows Xn or None, seconds, the exception or None)."""
    t0 = time.perf_counter()
    try:
        pred = np.asarray(model.predict(Xn)).astype(int) if n else np.zeros(0, int)
        return name, pred, time.perf_counter() - t0, None
    except Exception as exc:
        return name, None, time.perf_counter() - t0, exc


def _worst_case(det, report: dict, data: dict) -> dict | None:
    """The detector's first false alarm (else its longest run) with the flight's signals."""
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
    what = (f"false alarm, motor {e['motor']} named at t = {e['t_s']:.2f} s" if "motor" in e
            else f"no false alarm; longest run {e['longest']} of k {det.alarm_config['k']} ends at t = {e['t_s']:.2f} s")
    return {"t": t, "rates": g[RATES].to_numpy(), "setpoints": g[SETPOINTS].to_numpy(), "t_windows": t[det.P:],
            "cls": scan.cls, "run": scan.run, "k": int(det.alarm_config["k"]), "t_mark_s": float(e["t_s"]),
            "title": f"soak, {cond}, {e['flight_id']}: {what}"}


def _variants(v) -> list[tuple[int, float]]:
    """params ``soak.rule_variants``: [[k, min_probability], ...], k >= 1, probability in [0, 1]."""
    out = []
    for item in v:
        if not (isinstance(item, (list, tuple)) and len(item) == 2 and float(item[0]) == int(item[0]) >= 1
                and 0.0 <= float(item[1]) <= 1.0):
            raise ParamError("soak.rule_variants", f"each entry must be [k >= 1, min_probability in [0, 1]], got {item!r}")
        out.append((int(item[0]), float(item[1])))
    return out


def main() -> int:
    params = load_params()
    s = check_keys(block(params, "soak"), SOAK_KEYS, "soak")
    alarm = alarm_block(params)
    confidence = float(require(s, "confidence", "soak"))
    mission = require(block(params, "simulate"), "mission", "simulate")
    with stage_timer("soak"):
        from hexfdi_runtime import Detector

        det = Detector.load(DETECTOR)
        norm_info = read_json(NORM)
        norm, P, ctx = Normalizer.from_dict(norm_info), int(norm_info["P"]), Context.of_norm(norm_info)
        baselines = {p.stem: joblib.load(p) for p in sorted(Path(BASELINES).glob("*.joblib"))}
        test_sets = load_test_sets(TEST_SETS)
        data = _conditions(params, s, det, test_sets)
        report = {"alarm": {**alarm, "k": int(det.alarm_config["k"]),
                            "min_probability": float(det.alarm_config["min_probability"]),
                            "startup_s": float(det.alarm_config["startup_s"])},
                  "confidence": confidence, "conditions": {}, "models": {MODEL: {"conditions": {}}}}
        for name in baselines:
            report["models"][name] = {"conditions": {}}
        seconds = {MODEL: 0.0, **{name: 0.0 for name in baselines}}
        shipped_scans: list = []       # the healthy flights' scans at the shipped floor, for the trade-off
        # the baselines' predictions (numpy, BLAS and tree code that release the GIL) side by side on the
        # machine's cores; the results are taken in the models' order, so the report does not depend on it
        threads = max(1, int(require(block(params, "parallel"), "n_jobs", "parallel")))
        pool = ThreadPoolExecutor(max_workers=threads)
        for cond, (table, meta) in data.items():
            t0 = time.perf_counter()
            r = score_runtime(det, table, meta, cond, mission, confidence, keep=shipped_scans, workers=threads)
            seconds[MODEL] += time.perf_counter() - t0
            report["models"][MODEL]["conditions"][cond] = r
            report["conditions"][cond] = {"flights": r["flights"], "hours": r["hours"]}
            ids = [f for f in meta["flight_id"].astype(str) if f not in set(r["refused"])]
            w = make_windows(table, ids, P, ctx)
            Xn = norm.transform(w.X) if len(w) else w.X
            live = [(name, model) for name, model in baselines.items() if "error" not in report["models"][name]]
            for name, pred, took, exc in pool.map(lambda nm: _predict(*nm, Xn, len(w)), live):
                seconds[name] += took
                if exc is not None:        # a failing baseline is reported, the others go on
                    report["models"][name] = {"error": f"{type(exc).__name__}: {exc}"}
                    continue
                report["models"][name]["conditions"][cond] = score_windows(
                    pred, w.flight, w.step, w.t, meta, cond, mission, int(alarm["k"]), confidence,
                    det.startup_steps)
            print(f"soak: {cond}: {r['flights']} flights, {r['hours']:.2f} h, lstm_rf {r['false_alarms']} false "
                  f"alarms, longest run {r['longest_run']}", file=sys.stderr)
        for per in report["models"].values():
            if "error" not in per:
                per["all"] = totals(per["conditions"], confidence)
        pool.shutdown()
        print(f"soak: scoring time ({threads} threads for the baselines) "
              + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items()), file=sys.stderr)
        variants = require(s, "rule_variants", "soak") or []
        if variants:
            t0 = time.perf_counter()
            faulty = {name: t["table"] for name, t in test_sets.items()}
            report["rule_tradeoff"] = rule_tradeoff(
                lambda alarm: Detector.load(DETECTOR, alarm=alarm, streaming=False), _variants(variants), data, faulty,
                healthy_scans={float(det.alarm_config["min_probability"]): shipped_scans}, workers=threads)
            print(f"soak: alarm-rule trade-off over {len(variants)} variants in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
        worst = _worst_case(det, report, data)
        report["worst_case"] = None if worst is None else worst["title"]
        write_json(REPORT, report)
        Path(TABLE).write_text(table_md(report))
        if worst is not None:
            soak_figure(worst, FIGURE)
        else:   # an empty figure rather than a stale one
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(4, 1))
            fig.text(0.5, 0.5, "no flight scored", ha="center")
            fig.savefig(FIGURE)
            plt.close(fig)
        a = report["models"][MODEL]["all"]
        print(f"soak: lstm_rf {a['false_alarms']} false alarms in {a['hours']:.2f} h "
              f"(<= {a['false_alarms_per_hour_upper']:.2f}/h at {100 * confidence:.0f} %)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
