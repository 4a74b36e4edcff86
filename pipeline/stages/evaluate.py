"""DVC stage ``evaluate``: the detector (``lstm_rf``) on the test flights, clean and noisy."""

from __future__ import annotations

import sys

import numpy as np

from pipeline.evaluation import evaluate, noise_sweep
from pipeline.figures import confusion_figure, noise_figure
from pipeline.io import stage_timer, write_json
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.windowing import Windows

WINDOWS, SWEEP = "data/processed/windows.npz", "data/processed/noise_sweep.npz"
METRICS, NOISE = "reports/metrics.json", "reports/noise.json"
CONFUSION_PLOT, NOISE_PLOT = "reports/plots/confusion_lstm_rf.json", "reports/plots/noise.json"
FIGURES = "reports/figures"
NAME = "lstm_rf"


def main() -> int:
    with stage_timer("evaluate"):
        d = np.load(WINDOWS)
        n_classes = int(d["n_classes"])
        test = Windows.from_npz(d, "test")
        det = LstmForestDetector.load("models/detector", LstmForecaster.load("models/forecaster"))
        metrics, pred = evaluate(det, test, n_classes)
        s = np.load(SWEEP)
        levels = s["levels"].tolist()
        sweep = noise_sweep(det, levels, [s[f"X_{i}"] for i in range(len(levels))], test.y, n_classes)
        write_json(METRICS, {NAME: metrics})
        write_json(NOISE, {NAME: sweep})
        write_json(CONFUSION_PLOT, [{"actual": int(a), "predicted": int(b)} for a, b in zip(test.y, pred)])
        write_json(NOISE_PLOT, [{"model": NAME, **p} for p in sweep])
        confusion_figure(metrics["confusion_matrix"], f"{FIGURES}/confusion_{NAME}.png", f"{NAME} (test flights)")
        noise_figure({NAME: sweep}, f"{FIGURES}/noise.png")
        print(f"evaluate: {NAME} balanced accuracy {metrics['balanced_accuracy']:.4f}, F1 {metrics['f1']:.4f}, "
              f"median delay {metrics['detection_delay_steps_median']} steps", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
