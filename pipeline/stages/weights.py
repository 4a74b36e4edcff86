"""DVC stage ``weights``: class weights w_c = n / n_c (Eq. 2.13) of the training windows."""

from __future__ import annotations

import sys

import numpy as np

from pipeline.common.io import run_stage, stage_timer, write_json
from pipeline.prep.augment import class_weights

WINDOWS, OUT = "data/processed/windows.npz", "reports/class_weights.json"


def main() -> int:
    with stage_timer("weights"):
        d = np.load(WINDOWS)
        y, n_classes = d["train_y"], int(d["n_classes"])
        w = class_weights(y, n_classes)
        counts = np.bincount(y.astype(int), minlength=n_classes)
        write_json(OUT, {"weights": {str(k): v for k, v in w.items()},
                         "counts": {str(c): int(n) for c, n in enumerate(counts)}, "n_samples": int(len(y))})
        print(f"weights: {w}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
