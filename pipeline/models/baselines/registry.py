"""The baselines by name (:data:`BASELINES`, the names params.yaml ``baselines`` uses) and
:func:`make_baseline`, which builds one from its params.yaml entry."""

from __future__ import annotations

import inspect
from typing import Any, Mapping

from pipeline.common.errors import ParamError
from pipeline.models.baselines.base import _Baseline
from pipeline.models.baselines.forests import RandomForestBaseline, RotationForestBaseline
from pipeline.models.baselines.logistic import LogisticRegressionBaseline
from pipeline.models.baselines.residual import RateResidualBaseline
from pipeline.models.baselines.svm import SvmBaseline
from pipeline.models.baselines.torch_nets import LstmClassifierBaseline, MlpBaseline


BASELINES: dict[str, type[_Baseline]] = {
    "logistic_regression": LogisticRegressionBaseline,
    "svm": SvmBaseline,
    "random_forest": RandomForestBaseline,
    "rotation_forest": RotationForestBaseline,
    "mlp": MlpBaseline,
    "lstm_classifier": LstmClassifierBaseline,
    "rate_residual": RateResidualBaseline,
}

# Constructor arguments make_baseline fills from its keyword arguments, not from settings.
_INJECTED = {
    "lstm_classifier": {"forecaster"},
    "rate_residual": {"mean", "std", "rotor_xy_m", "spin", "k_moment", "inertia_kgm2"},
}


def baseline_settings(name: str) -> list[str]:
    """The setting keys params.yaml may give for baseline ``name``."""
    cls = BASELINES[name]
    keys = [k for k in inspect.signature(cls.__init__).parameters if k != "self"]
    return [k for k in keys if k not in _INJECTED.get(name, set())]


def make_baseline(name: str, settings: Mapping[str, Any] | None = None, *, forecaster=None, norm_mean=None,
                  norm_std=None, airframe=None, airframes: Mapping[str, Any] | None = None, seed: int = 0,
                  inputs: str = "rates_and_setpoints") -> _Baseline:
    """Build baseline ``name`` from its params.yaml entry ``settings`` (a mapping of constructor
    arguments; ``seed``, where the model has one, defaults to the ``seed`` given here).

    lstm_classifier needs ``forecaster`` (a fitted LstmForecaster); rate_residual needs
    ``norm_mean``/``norm_std`` (6,) and ``airframe`` (an Airframe, or a name resolved with
    ``airframe_from_params(airframe, airframes)``) and the windows' channels ``inputs``
    (window.inputs). Raises ParamError("baselines.<name>...", ...)
    for an unknown name, an unknown setting key (naming it) or an invalid value.
    """
    if name not in BASELINES:
        raise ParamError(f"baselines.{name}", f"unknown baseline {name!r} (known: {sorted(BASELINES)})")
    settings = dict(settings or {})
    allowed = baseline_settings(name)
    unknown = sorted(set(settings) - set(allowed))
    if unknown:
        raise ParamError(f"baselines.{name}", f"unknown settings {unknown} (known: {allowed})")
    kwargs: dict[str, Any] = {}
    if "seed" in allowed:
        kwargs["seed"] = int(seed)
    if "hidden" in settings and isinstance(settings["hidden"], list):
        settings["hidden"] = tuple(settings["hidden"])
    kwargs.update(settings)
    if name == "lstm_classifier":
        if forecaster is None:
            raise ParamError(f"baselines.{name}", "needs the pre-trained LSTM forecaster (forecaster=...)")
        model = LstmClassifierBaseline(forecaster=forecaster, **kwargs)
    elif name == "rate_residual":
        if norm_mean is None or norm_std is None:
            raise ParamError(f"baselines.{name}", "needs the normalisation statistics (norm_mean=, norm_std=)")
        if airframe is None:
            raise ParamError(f"baselines.{name}", "needs the airframe (an Airframe or its name)")
        if isinstance(airframe, str):
            from pipeline.sim.airframes import airframe_from_params

            airframe = airframe_from_params(airframe, airframes)
        model = RateResidualBaseline.from_airframe(airframe, norm_mean, norm_std, inputs=inputs, **kwargs)
    else:
        model = BASELINES[name](**kwargs)
    model.check_params()
    return model


def load_saved(path) -> _Baseline:
    """A fitted baseline saved by the baselines stage (joblib, ``models/baselines/<name>.joblib``).
    Unpickling runs this package's classes, so a stage that loads one imports it through here
    (and its DVC deps, made from the import graph, hold the baselines' code)."""
    import joblib

    return joblib.load(path)
