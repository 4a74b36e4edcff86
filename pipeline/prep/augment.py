"""Class weights and noise augmentation (pure functions).

Class weights follow the thesis's Eq. 2.13: ``w_c = n_samples / n_count(c)``.
Noise: ``X + N(0, level * sigma_channel)`` with sigma per channel from the training data, so
level 1.0 is noise as large as the signal's own spread (the thesis's 100 %).
"""

from __future__ import annotations

import numpy as np

from pipeline.common.errors import ParamError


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


def flight_rows(w) -> list[tuple[np.ndarray, np.ndarray]]:
    """The rows behind stride-1 windows, one flight at a time: [(window indices (m,), rows
    (m + P, d) or (m + P + 1, d) when the last window has a next step)]. Windows of a flight are
    consecutive (as :func:`pipeline.prep.windowing.make_windows` cuts them): window i is rows i..i+P."""
    out = []
    flight, step = np.asarray(w.flight), np.asarray(w.step)
    starts = np.flatnonzero(np.r_[True, (flight[1:] != flight[:-1]) | (np.diff(step) != 1)])
    for a, b in zip(starts, np.r_[starts[1:], len(flight)]):
        rows = np.concatenate([w.X[a], w.X[a + 1:b, -1]], axis=0)
        if w.has_next[b - 1]:
            rows = np.concatenate([rows, w.X_next[b - 1][None]], axis=0)
        out.append((np.arange(a, b), rows))
    return out


def noisy_windows(w, level: float, sigma: np.ndarray, rng: np.random.Generator, norm=None, context=None):
    """A copy of the (normalised) windows ``w`` with noise N(0, level * sigma) added to the rows
    of each flight, so overlapping windows share a row's noise, as on a real sensor; X_next is
    the next noisy row. With a ``context`` (:class:`pipeline.prep.windowing.Context`) the windows'
    C is recomputed from the noisy rows in rad/s (``norm``: the normaliser that made ``w``)."""
    from pipeline.prep.windowing import Windows

    L = w.X.shape[1]
    X, Xn, C = np.empty_like(w.X), np.zeros_like(w.X_next), np.array(w.C, np.float32, copy=True)
    for idx, rows in flight_rows(w):
        noisy = add_noise(rows, level, sigma, rng)
        m = len(idx)
        X[idx] = noisy[np.arange(m)[:, None] + np.arange(L)[None, :]]
        nxt = noisy[L:L + m]
        Xn[idx[:len(nxt)]] = nxt
        if context is not None and context.n_features and level > 0:
            C[idx] = context.features(norm.inverse(noisy[:m + L - 1]))[L - 1:]
    return Windows(X, w.y, w.flight, w.t, w.step, Xn, w.has_next, C)
