"""What every baseline shares: the window checks, the estimator base class (predict as the argmax
of predict_proba, ParamError paths ``baselines.<name>.<param>``) and the stratified subsample the
SVM and the rotation forest fit on.

X is (n, L, d) float32 windows, normalised per channel; y (n,) classes; sample_weight (n,) or None.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.validation import check_is_fitted

from pipeline.common.errors import ParamError

N_CHANNELS = 6


# --------------------------------------------------------------------------- helpers
def as_windows(X: np.ndarray) -> np.ndarray:
    """X as a float32 (n, L, d) array; ValueError for another shape."""
    X = np.asarray(X, dtype=np.float32)
    if X.ndim != 3:
        raise ValueError(f"X must be windows of shape (n, L, d), got shape {X.shape}")
    return X


def flatten_windows(X: np.ndarray) -> np.ndarray:
    """(n, L, d) windows -> (n, L * d) float32, step-major (step 0's six channels first)."""
    X = as_windows(X)
    return np.ascontiguousarray(X.reshape(len(X), -1))


def _check_y(X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    y = np.asarray(y)
    if y.shape != (len(X),):
        raise ValueError(f"y must have shape ({len(X)},), got {y.shape}")
    if sample_weight is not None:
        sample_weight = np.asarray(sample_weight, dtype=np.float64)
        if sample_weight.shape != (len(X),):
            raise ValueError(f"sample_weight must have shape ({len(X)},), got {sample_weight.shape}")
        if not (np.all(np.isfinite(sample_weight)) and np.all(sample_weight >= 0) and sample_weight.sum() > 0):
            raise ValueError("sample_weight must be finite, >= 0 and not all 0")
    return y, sample_weight


def _softmax(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _positive(prefix: str, name: str, value: Any, integer: bool = False, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok and integer:
        ok = float(value) == int(value)
    if not ok or not value > 0 or not math.isfinite(float(value)):
        kind = "an integer" if integer else "a number"
        raise ParamError(f"{prefix}.{name}", f"must be {kind} > 0, got {value!r}")


class _Baseline(ClassifierMixin, BaseEstimator):
    """Shared behaviour: predict = classes_[argmax predict_proba]; parameter checks."""

    name = ""  # registry name; ParamError paths are ``baselines.<name>.<param>``

    def _prefix(self) -> str:
        return f"baselines.{self.name}"

    def check_params(self) -> None:
        """Raise ParamError naming ``baselines.<name>.<param>`` for an invalid setting."""

    def predict(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self)
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def _fit_flat(self, model, X, y, sample_weight):
        """Fit an sklearn ``model`` on the flattened windows; it becomes ``model_``."""
        F = flatten_windows(X)
        y, sample_weight = _check_y(F, y, sample_weight)
        model.fit(F, y, sample_weight=sample_weight)
        self.model_ = model
        self.classes_ = model.classes_
        return self

    def _proba_flat(self, X):
        check_is_fitted(self)
        return self.model_.predict_proba(flatten_windows(X))

    def n_parameters(self) -> int | None:  # pragma: no cover - overridden
        return None


def stratified_subsample(y: np.ndarray, size: int, seed: int) -> np.ndarray:
    """Sorted indices of a seeded stratified subsample of ``size`` of ``len(y)`` items: each class
    keeps its share (largest remainders), at least one window of every class."""
    y = np.asarray(y)
    n = len(y)
    if size >= n:
        return np.arange(n)
    classes, counts = np.unique(y, return_counts=True)
    exact = counts * (size / n)
    take = np.maximum(np.floor(exact).astype(int), 1)
    take = np.minimum(take, counts)
    short = size - take.sum()
    if short > 0:
        for c in np.argsort(-(exact - np.floor(exact)), kind="stable"):
            if short == 0:
                break
            if take[c] < counts[c]:
                take[c] += 1
                short -= 1
    rng = np.random.default_rng(seed)
    picks = [rng.choice(np.flatnonzero(y == c), size=k, replace=False) for c, k in zip(classes, take)]
    return np.sort(np.concatenate(picks))
