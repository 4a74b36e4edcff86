"""DVC stage ``augment``: training noise augmentation and the evaluation noise sweep.

Noise N(0, level * sigma_channel) with sigma from the (normalised) training windows.
"""

from __future__ import annotations

import sys

import numpy as np

from pipeline.augment import add_noise, channel_sigma, noise_levels
from pipeline.io import run_stage, save_npz, stage_timer, write_json
from pipeline.params import block, check_keys, load_params

WINDOWS = "data/processed/windows.npz"
TRAIN, SWEEP, INFO = "data/processed/train_aug.npz", "data/processed/noise_sweep.npz", "data/processed/noise.json"


def main() -> int:
    p = check_keys(block(load_params(), "augment"), ["seed", "train_level", "train_copies", "sweep"], "augment")
    level, copies = float(p.get("train_level", 0.0)), int(p.get("train_copies", 0))
    sweep = p.get("sweep") or {}
    levels = noise_levels(float(sweep.get("start", 0.0)), float(sweep.get("stop", 1.8)), float(sweep.get("step", 0.2)))
    with stage_timer("augment"):
        d = np.load(WINDOWS)
        rng = np.random.default_rng(int(p.get("seed", 0)))
        X, Xn = d["train_X"], d["train_X_next"]
        sigma = channel_sigma(X)
        parts_X, parts_N = [X], [Xn]
        for _ in range(copies):
            parts_X.append(add_noise(X, level, sigma, rng))
            parts_N.append(add_noise(Xn[:, None, :], level, sigma, rng)[:, 0])
        rep = lambda k: np.concatenate([d[f"train_{k}"]] * (copies + 1))
        save_npz(TRAIN, X=np.concatenate(parts_X), X_next=np.concatenate(parts_N), y=rep("y"), flight=rep("flight"),
                 has_next=rep("has_next"))
        noisy = {f"X_{i}": add_noise(d["test_X"], lv, sigma, rng) for i, lv in enumerate(levels)}
        save_npz(SWEEP, levels=np.asarray(levels), **noisy)
        write_json(INFO, {"sigma": sigma, "levels": levels, "train_level": level, "train_copies": copies})
        print(f"augment: train {len(X) * (copies + 1)} windows, sweep {len(levels)} levels", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
