"""DVC stage ``baselines``: every model of params.yaml ``baselines`` on the detector's windows.

Each is fitted on the same training windows and class weights, then predicts the test windows
and every noise level. A model that fails is reported as failed with its error; the others go on.
"""

from __future__ import annotations

import sys
import time
import traceback
from pathlib import Path

import joblib
import numpy as np

from pipeline.common.cost import measure
from pipeline.common.errors import ParamError
from pipeline.common.io import read_json, run_stage, save_npz, stage_timer, write_json
from pipeline.common.params import block, load_params, require
from pipeline.models.baselines import make_baseline
from pipeline.models.lstm import LstmForecaster
from pipeline.prep.augment import sample_weights

TRAIN, WINDOWS, SWEEP = "data/processed/train_aug.npz", "data/processed/windows.npz", "data/processed/noise_sweep.npz"
NORM, WEIGHTS, FORECASTER = "data/processed/norm.json", "reports/class_weights.json", "models/forecaster"
MODELS, PREDICTIONS, REPORT = "models/baselines", "data/processed/baseline_predictions.npz", "reports/baselines.json"


def entries(params: dict) -> list[tuple[str, dict]]:
    """params.yaml ``baselines``: a list of {name: ..., <settings>}."""
    raw = params.get("baselines") or []
    if not isinstance(raw, list):
        raise ParamError("baselines", "must be a list of {name: <baseline>, <its settings>}")
    out = []
    for i, e in enumerate(raw):
        if not isinstance(e, dict) or "name" not in e:
            raise ParamError(f"baselines[{i}]", "needs a name")
        out.append((str(e["name"]), {k: v for k, v in e.items() if k != "name"}))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ParamError("baselines", f"a model is listed twice: {names}")
    return out


def run_baselines(items, X, y, w, X_test, noisy_tests, *, models_dir=None, **context):
    """Fit each (name, settings), predict the test windows and every noisy copy.

    Returns (predictions {"<name>__test", "<name>__noise_<i>": (n,) int8}, report {name: status,
    cost or error}). A model that fails anywhere is reported as failed; the others go on.
    """
    preds: dict[str, np.ndarray] = {}
    report: dict[str, dict] = {}
    for name, settings in items:
        try:
            model = make_baseline(name, settings, **context)
            _, cost = measure(lambda: model.fit(X, y, sample_weight=w))
            t0 = time.perf_counter()
            mine = {f"{name}__test": np.asarray(model.predict(X_test)).astype(np.int8)}
            predict_s = time.perf_counter() - t0
            for i, Xn in enumerate(noisy_tests):
                mine[f"{name}__noise_{i}"] = np.asarray(model.predict(Xn)).astype(np.int8)
            if models_dir:
                joblib.dump(model, f"{models_dir}/{name}.joblib")
            preds.update(mine)
            report[name] = {"status": "ok", "fit_seconds": cost.seconds,
                            "fit_peak_rss_increase_mb": cost.peak_rss_increase_mb,
                            "predict_seconds": predict_s, "n_parameters": model.n_parameters(),
                            "note": getattr(model, "fit_note_", "") or ""}
            print(f"baselines: {name} fitted in {cost.seconds:.1f} s", file=sys.stderr)
        except Exception as exc:  # a failing model is reported, the others still run
            report[name] = {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                            "traceback": traceback.format_exc(limit=3)}
            print(f"baselines: {name} FAILED: {type(exc).__name__}: {exc}", file=sys.stderr)
    return preds, report


def main() -> int:
    params = load_params()
    seed = int(require(block(params, "fit"), "seed", "fit"))
    airframe = require(block(params, "simulate"), "airframe", "simulate")
    with stage_timer("baselines"):
        tr, d, s = np.load(TRAIN), np.load(WINDOWS), np.load(SWEEP)
        w = sample_weights(tr["y"], read_json(WEIGHTS)["weights"])
        norm = read_json(NORM)
        forecaster = LstmForecaster.load(FORECASTER)
        levels = s["levels"].tolist()
        Path(MODELS).mkdir(parents=True, exist_ok=True)
        preds, report = run_baselines(
            entries(params), tr["X"], tr["y"], w, d["test_X"], [s[f"X_{i}"] for i in range(len(levels))],
            models_dir=MODELS, forecaster=forecaster, norm_mean=norm["mean"], norm_std=norm["std"],
            inputs=norm.get("inputs", "rates_and_setpoints"), airframe=airframe, airframes=block(params, "airframes"), seed=seed)
        save_npz(PREDICTIONS, **preds)
        write_json(REPORT, report)
    return 0


if __name__ == "__main__":
    run_stage(main)
