"""DVC stage ``fit``: the class-weighted random forest on [h_{P+1} | X_T]."""

from __future__ import annotations

import sys
import time

import numpy as np

from pipeline.augment import sample_weights
from pipeline.io import read_json, stage_timer, write_json
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.params import block, load_params

TRAIN, WEIGHTS, FORECASTER = "data/processed/train_aug.npz", "reports/class_weights.json", "models/forecaster"
OUT, REPORT = "models/detector", "reports/fit.json"


def main() -> int:
    p = block(load_params(), "fit")
    with stage_timer("fit"):
        d = np.load(TRAIN)
        w = sample_weights(d["y"], read_json(WEIGHTS)["weights"])
        t0 = time.perf_counter()
        det = LstmForestDetector(LstmForecaster.load(FORECASTER), **p).fit(d["X"], d["y"], sample_weight=w)
        det.save(OUT)
        write_json(REPORT, {"fit_seconds": time.perf_counter() - t0, "train_windows": int(len(d["y"])),
                            "classes": det.classes_.tolist()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
