"""Class weights and noise augmentation (pure functions).

Class weights follow the thesis's Eq. 2.13: ``w_c = n_samples / n_count(c)``.
Noise: ``X + N(0, level * sigma_channel)`` with sigma per channel from the training data, so
level 1.0 is noise as large as the signal's own spread (the thesis's 100 %).
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import ParamError


def class_weights(y: np.ndarray, n_classes: int) -> dict[int, float]:
    """w_c = n / n_c for every class present in y (classes 0..n_classes-1; absent classes omitted)."""
    y = np.asarray(y)
    n = len(y)
    counts = np.bincount(y[y >= 0].astype(int), minlength=n_classes)
    return {c: float(n / counts[c]) for c in range(n_classes) if counts[c] > 0}


def sample_weights(y: np.ndarray, weights: dict) -> np.ndarray:
    """Per-sample weight from a class-weight mapping (keys int or str)."""
    w = {int(k): float(v) for k, v in weights.items()}
    missing = sorted(set(np.unique(y).tolist()) - set(w))
    if missing:
        raise ValueError(f"no class weight for classes {missing}")
    return np.array([w[int(c)] for c in y], dtype=np.float64)


def channel_sigma(X: np.ndarray) -> np.ndarray:
    """Per-channel standard deviation over all steps of the windows X (n, L, d) -> (d,)."""
    return np.asarray(X, dtype=np.float64).reshape(-1, X.shape[-1]).std(axis=0)


def add_noise(X: np.ndarray, level: float, sigma: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """X + N(0, level * sigma) per channel; level 0 returns X unchanged (same values, a copy)."""
    if level < 0:
        raise ParamError("augment.level", f"noise level must be >= 0, got {level}")
    X = np.asarray(X, dtype=np.float32)
    if level == 0:
        return X.copy()
    noise = rng.standard_normal(X.shape) * (level * np.asarray(sigma, dtype=np.float64))
    return (X + noise).astype(np.float32)


def noise_levels(start: float, stop: float, step: float) -> list[float]:
    """Levels start, start+step, ..., stop (inclusive), rounded to 6 decimals."""
    if step <= 0 or stop < start:
        raise ParamError("augment.sweep", f"needs step > 0 and stop >= start, got {start}, {stop}, {step}")
    n = int(round((stop - start) / step)) + 1
    return [round(start + i * step, 6) for i in range(n)]
