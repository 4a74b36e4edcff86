"""The logistic regression baseline: sklearn's multinomial LogisticRegression on the flattened window."""

from __future__ import annotations

from sklearn.linear_model import LogisticRegression

from pipeline.models.baselines.base import _Baseline, _positive


class LogisticRegressionBaseline(_Baseline):
    """Multinomial logistic regression (lbfgs) on the flattened window.

    C: inverse L2 strength. max_iter: lbfgs iterations. seed: random_state.
    n_parameters(): coefficients + intercepts.
    """

    name = "logistic_regression"

    def __init__(self, C: float = 1.0, max_iter: int = 1000, seed: int = 0):
        self.C = C
        self.max_iter = max_iter
        self.seed = seed

    def check_params(self) -> None:
        _positive(self._prefix(), "C", self.C)
        _positive(self._prefix(), "max_iter", self.max_iter, integer=True)

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        model = LogisticRegression(C=float(self.C), max_iter=int(self.max_iter), random_state=int(self.seed))
        return self._fit_flat(model, X, y, sample_weight)

    def predict_proba(self, X):
        return self._proba_flat(X)

    def n_parameters(self):
        m = getattr(self, "model_", None)
        return None if m is None else int(m.coef_.size + m.intercept_.size)
