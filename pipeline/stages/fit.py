"""DVC stage ``fit``: the class-weighted random forest on [h_{P+1} | X_T | flight context]."""

from __future__ import annotations

import sys

import numpy as np

from pipeline.common.cost import measure
from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.common.params import block, build, load_params
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.prep.augment import sample_weights

TRAIN, WEIGHTS, FORECASTER = "data/processed/train_aug.npz", "reports/class_weights.json", "models/forecaster"
OUT, REPORT = "models/detector", "reports/fit.json"


def main() -> int:
    p = block(load_params(), "fit")
    with stage_timer("fit"):
        d = np.load(TRAIN)
        w = sample_weights(d["y"], read_json(WEIGHTS)["weights"])
        det = build(LstmForestDetector, p, "fit", forecaster=LstmForecaster.load(FORECASTER))
        C = d["C"] if "C" in d.files else None
        _, cost = measure(lambda: det.fit(d["X"], d["y"], sample_weight=w, context=C))
        det.save(OUT)
        write_json(REPORT, {"fit_seconds": cost.seconds, "fit_peak_rss_increase_mb": cost.peak_rss_increase_mb,
                            "train_windows": int(len(d["y"])), "classes": det.classes_.tolist(),
                            "n_features": int(det.forest_.n_features_in_), "n_context": det.n_context_})
    return 0


if __name__ == "__main__":
    run_stage(main)
