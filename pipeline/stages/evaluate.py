"""DVC stage ``evaluate``: the detector (``lstm_rf``) and every baseline on the test flights,
clean and with noise; metrics, noise curves, confusion matrices and figures."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.common.params import load_params
from pipeline.evaluation.alarm import alarm_block
from pipeline.evaluation.evaluate import evaluate, noise_sweep
from pipeline.evaluation.metrics import balanced_accuracy, classification_metrics, confusion_matrix, detection_delays
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.prep.windowing import Windows
from pipeline.reports.figures import confusion_figure, flights_figure, noise_figure
from pipeline.sources.table import RATES

WINDOWS, SWEEP = "data/processed/windows.npz", "data/processed/noise_sweep.npz"
BASELINE_PRED, BASELINE_REPORT = "data/processed/baseline_predictions.npz", "reports/baselines.json"
TABLE = "data/interim/valid.parquet"
METRICS, NOISE = "reports/metrics.json", "reports/noise.json"
CONFUSION_PLOT, NOISE_PLOT = "reports/plots/confusion_lstm_rf.json", "reports/plots/noise.json"
FIGURES = "reports/figures"
NAME = "lstm_rf"


def _cost(path: str) -> dict:
    p = Path(path)
    return read_json(p) if p.exists() else {}


def _example_flights(table: pd.DataFrame, test: Windows, pred: np.ndarray, n_classes: int) -> list[dict]:
    """One test flight per motor (the first by id) with its detection time."""
    delays = {d["flight_id"]: d for d in detection_delays(test.y, pred, test.flight, test.step)}
    out = []
    for motor in range(1, n_classes):
        cands = sorted(f for f, d in delays.items() if d["motor"] == motor)
        if not cands:
            continue
        fid = cands[0]
        d = delays[fid]
        rows = table[table["flight_id"].astype(str) == fid].sort_values("t")
        t = rows["t"].to_numpy()
        onset_s = float(t[d["onset_step"]])
        detect_s = None if d["delay_steps"] is None else float(t[d["onset_step"] + d["delay_steps"]])
        out.append({"flight_id": fid, "motor": motor, "t": t, "rates": rows[RATES].to_numpy(), "onset_s": onset_s,
                    "detect_s": detect_s, "delay_steps": d["delay_steps"]})
    return out


def main() -> int:
    with stage_timer("evaluate"):
        d = np.load(WINDOWS)
        n_classes = int(d["n_classes"])
        test = Windows.from_npz(d, "test")
        s = np.load(SWEEP)
        levels = s["levels"].tolist()
        det = LstmForestDetector.load("models/detector", LstmForecaster.load("models/forecaster"))
        m, pred = evaluate(det, test, n_classes, with_context=True,
                           alarm=alarm_block(load_params()))
        fit_cost, pre_cost = _cost("reports/fit.json"), _cost("reports/pretrain.json")
        m.update(status="ok", **det.parameter_counts(), note="fit time includes LSTM pretraining",
                 fit_seconds=fit_cost.get("fit_seconds", 0.0) + pre_cost.get("seconds", 0.0),
                 fit_peak_rss_increase_mb=max(fit_cost.get("fit_peak_rss_increase_mb", 0.0),
                                              pre_cost.get("peak_rss_increase_mb", 0.0)))
        metrics = {NAME: m}
        noise = {NAME: noise_sweep(det, levels, [s[f"X_{i}"] for i in range(len(levels))], test.y, n_classes,
                                   [s[f"C_{i}"] for i in range(len(levels))] if "C_0" in s.files else None)}
        preds = {NAME: pred}
        # Baselines: their predictions came from the baselines stage, the metrics are computed here alike.
        report = _cost(BASELINE_REPORT)
        bp = np.load(BASELINE_PRED) if Path(BASELINE_PRED).exists() else {}
        for name, info in report.items():
            if info.get("status") != "ok":
                metrics[name] = {"status": "failed", "error": info.get("error", "unknown error")}
                continue
            p = bp[f"{name}__test"].astype(int)
            mm = classification_metrics(test.y, p, test.flight, test.step, n_classes)
            mm.update(status="ok", fit_seconds=info["fit_seconds"],
                      fit_peak_rss_increase_mb=info["fit_peak_rss_increase_mb"],
                      predict_seconds=info["predict_seconds"],
                      predict_ms_per_1000_windows=1e6 * info["predict_seconds"] / max(len(test), 1),
                      n_parameters=info.get("n_parameters"), note=info.get("note", ""))
            metrics[name] = mm
            preds[name] = p
            noise[name] = [{"level": float(lv), "balanced_accuracy": balanced_accuracy(
                confusion_matrix(test.y, bp[f"{name}__noise_{i}"].astype(int), n_classes))}
                for i, lv in enumerate(levels)]
        write_json(METRICS, metrics)
        write_json(NOISE, noise)
        write_json(CONFUSION_PLOT, [{"actual": int(a), "predicted": int(b)} for a, b in zip(test.y, pred)])
        write_json(NOISE_PLOT, [{"model": k, **p} for k, pts in noise.items() for p in pts])
        for name, p in preds.items():
            confusion_figure(metrics[name]["confusion_matrix"], f"{FIGURES}/confusion_{name}.png",
                             f"{name} (test flights)")
        noise_figure(noise, f"{FIGURES}/noise.png")
        flights_figure(_example_flights(pd.read_parquet(TABLE), test, pred, n_classes), f"{FIGURES}/flights.png")
        for name, mm in metrics.items():
            if mm.get("status") == "ok":
                print(f"evaluate: {name}: balanced accuracy {mm['balanced_accuracy']:.4f}, F1 {mm['f1']:.4f}, "
                      f"median delay {mm['detection_delay_steps_median']} steps", file=sys.stderr)
            else:
                print(f"evaluate: {name}: FAILED ({mm['error']})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
