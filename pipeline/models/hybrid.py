"""The detector, ``lstm_rf``: frozen LSTM features [h_{P+1} | X_T] into a class-weighted random
forest (REFERENCE.md section 1: L = 20 trees, Gini, weights w_c = n / n_c, majority vote).

Estimator interface as scikit-learn: ``fit(X, y, sample_weight)``, ``predict(X)``,
``predict_proba(X)``; X is (n, P + 1, 6) normalised windows, y (n,) classes 0..N. Beyond the
thesis, the forest can also read each window's flight context (``context=``, (n, c) rad/s,
:class:`pipeline.windowing.Context`): [h_{P+1} | X_T | c_T].
"""

from __future__ import annotations

import os
from pathlib import Path

import joblib
import numpy as np
from sklearn.ensemble import RandomForestClassifier

from pipeline.models.lstm import LstmForecaster


def make_forest(n_estimators: int = 20, max_depth: int | None = None, min_samples_leaf: int = 1,
                max_features: str | float | int = "sqrt", criterion: str = "gini", seed: int = 0,
                n_jobs: int = 1) -> RandomForestClassifier:
    """The random forest both the detector and the raw-window baseline use (settings as params.yaml)."""
    return RandomForestClassifier(
        n_estimators=int(n_estimators), max_depth=None if max_depth is None else int(max_depth),
        min_samples_leaf=int(min_samples_leaf), max_features=max_features, criterion=criterion,
        random_state=int(seed), n_jobs=n_jobs)


def tree_nodes(trees) -> int:
    """Total node count of fitted sklearn trees."""
    return int(sum(t.tree_.node_count for t in trees))


def hybrid_features(forecaster: LstmForecaster, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
    """[h_{P+1} | X_T | context]: (n, hidden_size + 6 + c) float32 (context (n, c), or None)."""
    X = np.asarray(X, dtype=np.float32)
    parts = [forecaster.encode(X), X[:, -1, :]]
    if context is not None:
        context = np.asarray(context, dtype=np.float32)
        if context.shape[0] != len(X) or context.ndim != 2:
            raise ValueError(f"context must be ({len(X)}, c), got {context.shape}")
        parts.append(context)
    return np.concatenate(parts, axis=1)


class LstmForestDetector:
    """LSTM hidden state + current state -> random forest.

    forecaster: a fitted :class:`LstmForecaster` (frozen; not refitted by ``fit``).
    n_estimators, max_depth, min_samples_leaf, max_features, criterion: the forest's settings.
    seed: the forest's random_state. n_jobs: forest threads.
    """

    def __init__(self, forecaster: LstmForecaster, n_estimators: int = 20, max_depth: int | None = None,
                 min_samples_leaf: int = 1, max_features: str | float | int = "sqrt", criterion: str = "gini",
                 seed: int = 0, n_jobs: int = 1):
        self.forecaster = forecaster
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.criterion = criterion
        self.seed = seed
        self.n_jobs = n_jobs
        self.forest_: RandomForestClassifier | None = None

    def features(self, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        return hybrid_features(self.forecaster, X, context)

    @property
    def n_context_(self) -> int:
        """Context columns the fitted forest reads after [h | X_T]."""
        return int(self.forest_.n_features_in_) - self.forecaster.hidden_size - self.forecaster._check().head.out_features

    def _context(self, X: np.ndarray, context: np.ndarray | None) -> np.ndarray | None:
        c = 0 if context is None else np.shape(context)[1]
        if c != self.n_context_:
            raise ValueError(f"the forest was fitted with {self.n_context_} context columns, got {c}")
        return context if c else None

    def fit(self, X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None = None,
            context: np.ndarray | None = None) -> "LstmForestDetector":
        self.forest_ = make_forest(self.n_estimators, self.max_depth, self.min_samples_leaf, self.max_features,
                                   self.criterion, self.seed, self.n_jobs)
        ctx = None if context is None or np.shape(context)[1] == 0 else context
        self.forest_.fit(self.features(X, ctx), np.asarray(y), sample_weight=sample_weight)
        self.classes_ = self.forest_.classes_
        return self

    def predict_proba(self, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        return self.forest_.predict_proba(self.features(X, self._context(X, context)))

    def predict(self, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X, context), axis=1)]

    def n_parameters(self) -> int:
        """LSTM weights (its projection head included) plus forest tree nodes."""
        return self.forecaster.n_parameters() + tree_nodes(self.forest_.estimators_)

    def save(self, path: str | os.PathLike) -> None:
        """Forest to ``<path>/forest.joblib``; the forecaster is saved separately (pretrain stage)."""
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        joblib.dump(self.forest_, p / "forest.joblib")

    @classmethod
    def load(cls, path: str | os.PathLike, forecaster: LstmForecaster) -> "LstmForestDetector":
        forest = joblib.load(Path(path) / "forest.joblib")
        self = cls(forecaster, n_estimators=forest.n_estimators, max_depth=forest.max_depth,
                   min_samples_leaf=forest.min_samples_leaf, max_features=forest.max_features,
                   criterion=forest.criterion, seed=forest.random_state)
        self.forest_ = forest
        self.classes_ = forest.classes_
        return self
