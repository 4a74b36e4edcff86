"""The detector, ``lstm_rf``: frozen LSTM features [h_{P+1} | X_T] into a class-weighted random
forest (REFERENCE.md section 1: L = 20 trees, Gini, weights w_c = n / n_c, majority vote).

Estimator interface as scikit-learn: ``fit(X, y, sample_weight)``, ``predict(X)``,
``predict_proba(X)``; X is (n, P + 1, 6) normalised windows, y (n,) classes 0..N.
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


def hybrid_features(forecaster: LstmForecaster, X: np.ndarray) -> np.ndarray:
    """[h_{P+1} | X_T]: (n, hidden_size + 6) float32."""
    X = np.asarray(X, dtype=np.float32)
    return np.concatenate([forecaster.encode(X), X[:, -1, :]], axis=1)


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

    def features(self, X: np.ndarray) -> np.ndarray:
        return hybrid_features(self.forecaster, X)

    def fit(self, X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None = None) -> "LstmForestDetector":
        self.forest_ = make_forest(self.n_estimators, self.max_depth, self.min_samples_leaf, self.max_features,
                                   self.criterion, self.seed, self.n_jobs)
        self.forest_.fit(self.features(X), np.asarray(y), sample_weight=sample_weight)
        self.classes_ = self.forest_.classes_
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.forest_.predict_proba(self.features(X))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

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
