"""The detector, ``lstm_rf``: frozen LSTM features [h_{P+1} | X_T] into a class-weighted random
forest (REFERENCE.md section 1: L = 20 trees, Gini, weights w_c = n / n_c, majority vote).

Estimator interface as scikit-learn: ``fit(X, y, sample_weight)``, ``predict(X)``,
``predict_proba(X)``; X is (n, P + 1, 6) normalised windows, y (n,) classes 0..N. Beyond the
thesis, the forest can also read each window's flight context (``context=``, (n, c) rad/s,
:class:`pipeline.prep.windowing.Context`): [h_{P+1} | X_T | c_T].
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import joblib
import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.ensemble import RandomForestClassifier
from sklearn.utils.validation import check_is_fitted

from hexfdi_runtime.parameters import detector_parameter_count
from pipeline.common.errors import ParamError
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


class LstmForestDetector(ClassifierMixin, BaseEstimator):
    """LSTM hidden state + current state -> random forest.

    forecaster: a fitted :class:`LstmForecaster` (frozen; not refitted by ``fit``).
    n_estimators, max_depth, min_samples_leaf, max_features, criterion: the forest's settings.
    seed: the forest's random_state. n_jobs: forest threads. All stored as given.

    Fitted attributes: ``forest_`` (the sklearn forest), ``classes_`` (n_classes,) and
    ``n_context_``; ``predict``, ``predict_proba``, ``save`` and ``n_parameters`` raise
    ``NotFittedError`` before ``fit``. ``clone`` shares the fitted forecaster (it is an input,
    not something ``fit`` learns) and copies the forest settings.
    """

    def __init__(self, forecaster: LstmForecaster | None = None, n_estimators: int = 20,
                 max_depth: int | None = None, min_samples_leaf: int = 1, max_features: str | float | int = "sqrt",
                 criterion: str = "gini", seed: int = 0, n_jobs: int = 1):
        self.forecaster = forecaster
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.criterion = criterion
        self.seed = seed
        self.n_jobs = n_jobs

    def __sklearn_clone__(self):
        params = self.get_params(deep=False)
        fc = params.pop("forecaster")
        return type(self)(forecaster=fc, **{k: clone(v, safe=False) for k, v in params.items()})

    def check_params(self) -> None:
        """Raise :class:`ParamError` naming ``fit.<key>`` for an invalid forest setting, or
        ``fit.forecaster`` when no forecaster is given (``fit`` calls it first)."""
        for name, low, allow_none in (("n_estimators", 1, False), ("max_depth", 1, True),
                                      ("min_samples_leaf", 1, False), ("seed", 0, False)):
            value = getattr(self, name)
            if value is None and allow_none:
                continue
            ok = (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
                  and math.isfinite(value) and float(value) == int(value) and value >= low)
            if not ok:
                raise ParamError(f"fit.{name}", f"must be an integer >= {low}{' or null' if allow_none else ''}, "
                                                f"got {value!r}")
        if self.criterion not in ("gini", "entropy", "log_loss"):
            raise ParamError("fit.criterion", f"must be gini, entropy or log_loss, got {self.criterion!r}")
        if self.forecaster is None or not hasattr(self.forecaster, "encode"):
            raise ParamError("fit.forecaster", "needs a fitted LstmForecaster (the pretrain stage's output)")

    def features(self, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """[h_{P+1} | X_T | context] of normalised windows X (n, L, 6): (n, H + 6 + c) float32."""
        return hybrid_features(self.forecaster, X, context)

    def _context(self, X: np.ndarray, context: np.ndarray | None) -> np.ndarray | None:
        c = 0 if context is None else np.shape(context)[1]
        if c != self.n_context_:
            raise ValueError(f"the forest was fitted with {self.n_context_} context columns, got {c}")
        return context if c else None

    def fit(self, X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None = None,
            context: np.ndarray | None = None) -> "LstmForestDetector":
        """Fit the forest on the features of windows X (n, L, 6), classes y (n,), weights (n,)
        and the flight context (n, c) rad/s (None or c = 0: none)."""
        self.check_params()
        forest = make_forest(self.n_estimators, self.max_depth, self.min_samples_leaf, self.max_features,
                             self.criterion, self.seed, self.n_jobs)
        ctx = None if context is None or np.shape(context)[1] == 0 else context
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 3:
            raise ValueError(f"X must be windows of shape (n, L, d), got shape {X.shape}")
        if y is None:
            raise ValueError("LstmForestDetector requires y to be passed, but the target y is None")
        y = np.asarray(y)
        if y.shape != (len(X),):
            raise ValueError(f"y must have shape ({len(X)},), got {y.shape}")
        F = self.features(X, ctx)
        forest.fit(F, y, sample_weight=sample_weight)
        self._set_fitted(forest, n_context=0 if ctx is None else np.shape(ctx)[1])
        return self

    def _set_fitted(self, forest: RandomForestClassifier, n_context: int) -> None:
        self.forest_ = forest
        self.classes_ = forest.classes_
        self.n_context_ = int(n_context)

    def predict_proba(self, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Class probabilities (n, n_classes), columns in ``classes_`` order."""
        check_is_fitted(self, "forest_")
        return self.forest_.predict_proba(self.features(X, self._context(X, context)))

    def predict(self, X: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """Predicted class (n,): 0 healthy, i motor i."""
        check_is_fitted(self, "forest_")
        return self.classes_[np.argmax(self.predict_proba(X, context), axis=1)]

    def n_parameters(self) -> int:
        """What the detector computes with: :func:`hexfdi_runtime.detector_parameter_count` of its
        LSTM layer and forest (the forecaster's projection head, used only in pretraining, is not
        counted), the same number ``detector.npz`` reports."""
        return self.parameter_counts()["n_parameters"]

    def parameter_counts(self) -> dict[str, int]:
        """``n_lstm_parameters``, ``n_forest_parameters`` and their sum ``n_parameters``
        (:func:`hexfdi_runtime.detector_parameter_count`)."""
        check_is_fitted(self, "forest_")
        check_is_fitted(self.forecaster, "net_")
        lstm = self.forecaster.net_.lstm
        trees = [t.tree_ for t in self.forest_.estimators_]
        nodes = int(sum(t.node_count for t in trees))
        leaves = int(sum(t.n_leaves for t in trees))
        return detector_parameter_count(lstm.input_size, lstm.hidden_size, nodes, leaves, len(self.classes_))

    def save(self, path: str | os.PathLike) -> None:
        """Forest to ``<path>/forest.joblib``; the forecaster is saved separately (pretrain stage)."""
        check_is_fitted(self, "forest_")
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        joblib.dump(self.forest_, p / "forest.joblib")

    @classmethod
    def load(cls, path: str | os.PathLike, forecaster: LstmForecaster) -> "LstmForestDetector":
        """The fitted detector :meth:`save` wrote to ``path``, on the fitted ``forecaster``."""
        forest = joblib.load(Path(path) / "forest.joblib")
        self = cls(forecaster, n_estimators=forest.n_estimators, max_depth=forest.max_depth,
                   min_samples_leaf=forest.min_samples_leaf, max_features=forest.max_features,
                   criterion=forest.criterion, seed=forest.random_state)
        check_is_fitted(forecaster, "net_")
        self._set_fitted(forest, int(forest.n_features_in_) - forecaster.net_.lstm.hidden_size - forecaster.n_inputs_)
        return self
