"""DVC stage ``augment``: training noise augmentation and the evaluation noise sweep.

Noise N(0, level * sigma_channel) with sigma from the (normalised) training windows, added to
each flight's rows (overlapping windows share a row's noise); the flight context is recomputed
from the noisy rows.
"""

from __future__ import annotations

import sys

import numpy as np

from pipeline.common.io import read_json, run_stage, save_npz, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.prep.augment import channel_sigma, noise_levels, noisy_windows
from pipeline.prep.windowing import Context, Normalizer, Windows

WINDOWS, NORM = "data/processed/windows.npz", "data/processed/norm.json"
TRAIN, SWEEP, INFO = "data/processed/train_aug.npz", "data/processed/noise_sweep.npz", "data/processed/noise.json"


def main() -> int:
    p = check_keys(block(load_params(), "augment"), ["seed", "train_level", "train_copies", "sweep"], "augment")
    level, copies = float(require(p, "train_level", "augment")), int(require(p, "train_copies", "augment"))
    sweep = require(p, "sweep", "augment")
    levels = noise_levels(*(float(require(sweep, k, "augment.sweep")) for k in ("start", "stop", "step")))
    with stage_timer("augment"):
        d = np.load(WINDOWS)
        info = read_json(NORM)
        norm, ctx = Normalizer.from_dict(info), Context.of_norm(info)
        rng = np.random.default_rng(int(require(p, "seed", "augment")))
        train = Windows.from_npz(d, "train")
        sigma = channel_sigma(train.X)
        parts = [train] + [noisy_windows(train, level, sigma, rng, norm, ctx) for _ in range(copies)]
        cat = lambda k: np.concatenate([getattr(w, k) for w in parts])
        save_npz(TRAIN, X=cat("X"), X_next=cat("X_next"), y=cat("y"), flight=cat("flight"), has_next=cat("has_next"),
                 C=cat("C"))
        test = Windows.from_npz(d, "test")
        noisy = {}
        for i, lv in enumerate(levels):
            w = noisy_windows(test, lv, sigma, rng, norm, ctx)
            noisy[f"X_{i}"], noisy[f"C_{i}"] = w.X, w.C
        save_npz(SWEEP, levels=np.asarray(levels), **noisy)
        write_json(INFO, {"sigma": sigma, "levels": levels, "train_level": level, "train_copies": copies})
        print(f"augment: train {len(train) * (copies + 1)} windows, sweep {len(levels)} levels", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
