"""DVC stage ``track``: log the pipeline result to MLflow and gate the champion alias.

The run: reports/headline.json as the metrics ``headline.*``, reports/metrics.json as ``eval.*``,
pretrain.json as ``pretrain.*`` and recovery.json's survival rates as ``recovery.*``, the loss and noise curves, every report as an artifact."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.closedloop.metrics import recovery_metrics
from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, repo_root, require, require_all
from pipeline.evaluation.alarm import alarm_block
from pipeline.ops.gate import GATE_KEYS, GateConfig, GateInputs
from pipeline.ops.tracking import ModelInputs, RunInputs, artifacts_sha256, track_run
from pipeline.prep.windowing import make_windows

OUT = "reports/mlflow.json"
HEADLINE = "reports/headline.json"
RECOVERY = "reports/recovery.json"
PIP_REQUIREMENTS = ["numpy", "pandas", "scikit-learn", "torch", "joblib", "mlflow", "hexfdi"]


def _windows_of(L: int, flight_ids: list[str], context=None):
    """Labelled raw windows (length L) of these flights from the validated flight table, with
    their flight ``context`` (a :class:`pipeline.prep.windowing.Context`, None: none)."""
    w = make_windows(pd.read_parquet("data/interim/valid.parquet"), flight_ids, L - 1, context)
    return w.subset(w.y >= 0)


def _soak_windows_of(L: int, context=None):
    """The soak's healthy raw windows (length L, data/soak from stage simulate_soak) with the flight
    context a model reads: the gate's false-alarm check on hours of healthy flight."""
    table = pd.read_parquet("data/soak/flights.parquet")
    return make_windows(table, table["flight_id"].astype(str).unique().tolist(), L - 1, context)


def _test_flights() -> list[str]:
    splits = pd.read_csv("data/processed/splits.csv")
    return splits.loc[splits["split"] == "test", "flight_id"].astype(str).tolist()


def _latency_p50_ms() -> float | None:
    """The exported runtime's streaming p50 from the profile stage (reports/latency.json)."""
    p50 = read_json("reports/latency.json").get("models", {}).get("runtime_streaming", {}).get("p50_ms")
    return None if p50 is None else float(p50)


def main() -> int:
    params = load_params()
    p = check_keys(block(params, "track"), ["experiment", "model_name", "champion_alias", "gate"], "track")
    gate = GateConfig.from_params(require_all(require(p, "gate", "track"), GATE_KEYS, "track.gate"))
    alarm = alarm_block(params)
    root = repo_root()
    with stage_timer("track"):
        import mlflow

        from pipeline.models.pyfunc import DetectorPyfunc

        name = require(p, "model_name", "track")

        artifacts = {"forecaster": "models/forecaster", "detector": "models/detector", "norm": "data/processed/norm.json"}

        def log_detector():
            return mlflow.pyfunc.log_model(name="detector", python_model=DetectorPyfunc(), registered_model_name=name,
                                           artifacts=artifacts, pip_requirements=PIP_REQUIREMENTS)

        history = read_json("models/forecaster/forecaster.json")["history"]
        noise = read_json("reports/noise.json")
        curves = {"pretrain.train_loss": [(h["epoch"], h["train_loss"]) for h in history],
                  "pretrain.val_loss": [(h["epoch"], h["val_loss"]) for h in history]}
        for model, pts in noise.items():
            curves[f"noise.{model}.balanced_accuracy"] = [(i, pt["balanced_accuracy"]) for i, pt in enumerate(pts)]
        metrics = {"eval": read_json("reports/metrics.json"), "pretrain": read_json("reports/pretrain.json"),
                   "recovery": recovery_metrics(read_json(RECOVERY))}
        n_classes = int(np.load("data/processed/windows.npz")["n_classes"])
        run = RunInputs(root=root, experiment=require(p, "experiment", "track"), params=params, metrics=metrics,
                        curves=curves, reports_dir="reports", headline=read_json(HEADLINE))
        model = ModelInputs(log_detector=log_detector, model_name=name, alias=require(p, "champion_alias", "track"),
                            model_sha256=artifacts_sha256(artifacts))
        gate_inputs = GateInputs(windows_of=_windows_of, test_flights=_test_flights(), n_classes=n_classes,
                                 config=gate, alarm=alarm, latency_p50_ms=_latency_p50_ms(),
                                 soak_windows_of=_soak_windows_of)
        res = track_run(run, model, gate_inputs)
        write_json(OUT, res)
        print(f"track: run {res['run_name']} ({res['run_id']}), {name} v{res['model_version']}, "
              f"champion v{res['champion_version']} ({res['reason']})", file=sys.stderr)
        server = res["tracking_uri"].startswith(("http://", "https://"))
        ui = res["tracking_uri"].rstrip("/") if server else "http://127.0.0.1:5000"
        print(f"track: the runs with the headline columns: {ui}/{res['ui_path']}{'' if server else ' (make ui)'}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
