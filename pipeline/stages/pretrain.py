"""DVC stage ``pretrain``: the state-forecasting LSTM on next-step MSE, early-stopped."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from pipeline.common.cost import measure
from pipeline.common.io import run_stage, stage_timer, write_json
from pipeline.common.params import block, build, load_params
from pipeline.models.lstm import LstmForecaster

TRAIN, OUT = "data/processed/train_aug.npz", "models/forecaster"
METRICS, PLOT = "reports/pretrain.json", "reports/plots/pretrain_loss.csv"


def main() -> int:
    p = block(load_params(), "pretrain")
    with stage_timer("pretrain"):
        d = np.load(TRAIN)
        m = d["has_next"]
        log = lambda r: print(f"pretrain: epoch {r['epoch']} train MSE {r['train_loss']:.5f} "
                              f"val MSE {r['val_loss']:.5f} ({r['seconds']:.1f} s)", file=sys.stderr)
        model = build(LstmForecaster, p, "pretrain")
        _, cost = measure(lambda: model.fit(d["X"][m], d["X_next"][m], groups=d["flight"][m], on_epoch=log))
        model.save(OUT)
        h = model.history_
        Path(PLOT).parent.mkdir(parents=True, exist_ok=True)
        with open(PLOT, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["epoch", "train_loss", "val_loss"], lineterminator="\n")
            w.writeheader()
            for row in h:
                w.writerow({k: row[k] for k in ("epoch", "train_loss", "val_loss")})
        write_json(METRICS, {"epochs": len(h), "best_val_loss": model.best_val_loss_,
                             "final_train_loss": h[-1]["train_loss"], "n_parameters": model.n_parameters(),
                             "train_sequences": int(m.sum()), "seconds": cost.seconds,
                             "peak_rss_increase_mb": cost.peak_rss_increase_mb})
        print(f"pretrain: {len(h)} epochs, best val MSE {model.best_val_loss_:.5f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
