"""The detector as an MLflow pyfunc model: takes RAW windows, applies its own normaliser.

Input: array (n, L, 6) or (n, L * 6) of raw windows in rad/s (L >= the model's window length;
the last ``window_length`` steps are used). Output: (n,) predicted class, 0 healthy, i motor i.

A detector with a flight context (norm.json ``context``) reads each window's context too: pass
``{"windows": X, "context": C}`` with C (n, c) the rows of
:meth:`pipeline.prep.windowing.Context.features` of each window's flight at its last step; with
windows alone, each window's own L steps are taken as its flight so far (give windows with a few
seconds of history, L >> P + 1, for a meaningful context).
"""

from __future__ import annotations

import json
import warnings

import mlflow.pyfunc
import numpy as np

# The input is a plain numpy array; MLflow's type-hint validation is not used here.
warnings.filterwarnings("ignore", message=r"(?s).*Add type hints to the `predict` method")


class DetectorPyfunc(mlflow.pyfunc.PythonModel):
    def load_context(self, context):
        from pipeline.models.hybrid import LstmForestDetector
        from pipeline.models.lstm import LstmForecaster
        from pipeline.prep.windowing import Context, Normalizer

        with open(context.artifacts["norm"]) as f:
            info = json.load(f)
        self.normalizer = Normalizer.from_dict(info)
        self.context = Context.of_norm(info)
        self.window_length = int(info["P"]) + 1
        self.detector = LstmForestDetector.load(context.artifacts["detector"],
                                                LstmForecaster.load(context.artifacts["forecaster"]))

    def _inputs(self, model_input) -> tuple[np.ndarray, np.ndarray | None]:
        """(normalised windows (n, window_length, 6), context (n, c) or None)."""
        C = None
        if isinstance(model_input, dict):
            C, model_input = model_input.get("context"), model_input["windows"]
        X = np.asarray(model_input, dtype=np.float32)
        if X.ndim == 2:
            X = X.reshape(len(X), -1, 6)
        if X.ndim != 3 or X.shape[2] != 6 or X.shape[1] < self.window_length:
            raise ValueError(f"expected raw windows (n, >= {self.window_length}, 6), got {X.shape}")
        if not self.context.n_features:
            C = None
        elif C is None:
            C = np.stack([self.context.features(w)[-1] for w in X]) if len(X) else \
                np.zeros((0, self.context.n_features), np.float32)
        return self.normalizer.transform(X[:, -self.window_length:]), C

    def predict(self, context, model_input, params=None):
        return self.detector.predict(*self._inputs(model_input))

    def predict_proba(self, model_input) -> np.ndarray:
        return self.detector.predict_proba(*self._inputs(model_input))
