"""Every estimator in pipeline/models keeps scikit-learn's contract: parameters stored as given
in ``__init__`` and nothing else set there, ``get_params`` / ``set_params`` / ``clone`` work,
validation in ``fit``, ``NotFittedError`` before ``fit``, and sklearn's own API checks pass.

sklearn's data checks (``check_estimator``'s fit and predict checks) feed 2-D (n, d) arrays,
some sparse; these models take 3-D windows (n, L, 6) and the ones built on the LSTM need a
fitted forecaster (or, for rate_residual, the normaliser and the airframe) given to them. Those
checks are run too and must fail for exactly those reasons (:func:`test_data_checks_fail_only_on_the_window_input`).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.utils import estimator_checks as ec

from pipeline.common.errors import ParamError
from pipeline.common.params import build
from pipeline.models.baselines import BASELINES, make_baseline
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster

# sklearn's checks of the API alone (no data), which apply to every model here.
API_CHECKS = ["check_estimator_cloneable", "check_estimator_repr", "check_no_attributes_set_in_init",
              "check_parameters_default_constructible", "check_get_params_invariance", "check_set_params",
              "check_do_not_raise_errors_in_init_or_set_params", "check_estimators_unfitted", "check_mixin_order",
              "check_estimator_tags_renamed", "check_valid_tag_types"]
# Why a data check cannot pass: the message of the error it meets (in its exception chain).
WINDOWS_ONLY = ("X must be windows of shape (n, L, d)", "X must be (n, L, d)")
SPARSE_CHECKS = {"check_estimator_sparse_tag", "check_estimator_sparse_array", "check_estimator_sparse_matrix"}

SMALL = {"logistic_regression": {"max_iter": 200}, "svm": {"max_train_samples": 60},
         "random_forest": {"n_estimators": 3}, "rotation_forest": {"n_estimators": 2},
         "mlp": {"epochs": 2, "batch_size": 32, "hidden": [8]}, "lstm_classifier": {"epochs": 2, "batch_size": 32},
         "rate_residual": {}}
NAMES = ["lstm_forecaster", "lstm_rf"] + list(BASELINES)


@pytest.fixture(scope="module")
def data():
    """Tiny windows (70, 4, 6), classes 0..6 (y), next steps (70, 6), flight ids (70,)."""
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(7), 10)
    X = rng.normal(size=(len(y), 4, 6)).astype(np.float32)
    for c in range(1, 7):
        X[y == c, :, c - 1] += 2.0
    return X, y, rng.normal(size=(len(y), 6)).astype(np.float32), np.arange(len(y)) % 7


@pytest.fixture(scope="module")
def forecaster(data):
    X, _, X_next, groups = data
    return LstmForecaster(hidden_size=4, max_epochs=1, batch_size=32).fit(X, X_next, groups, progress=False)


def make(name: str, forecaster=None):
    """An unfitted estimator ``name`` with tiny settings (the LSTM-based ones on ``forecaster``)."""
    if name == "lstm_forecaster":
        return LstmForecaster(hidden_size=4, max_epochs=1, batch_size=32)
    if name == "lstm_rf":
        return LstmForestDetector(forecaster, n_estimators=3)
    return make_baseline(name, SMALL[name], forecaster=forecaster, norm_mean=[0.0] * 6, norm_std=[1.0] * 6,
                         airframe="typhoon_h480")


def fit(est, data):
    X, y, X_next, groups = data
    if isinstance(est, LstmForecaster):
        return est.fit(X, X_next, groups, progress=False)
    return est.fit(X, y)


def outputs(est, X) -> np.ndarray:
    return est.predict(X) if isinstance(est, LstmForecaster) else est.predict_proba(X)


@pytest.mark.parametrize("name", NAMES)
def test_init_stores_the_parameters_and_nothing_else(name, forecaster):
    est = make(name, forecaster)
    assert set(vars(est)) == set(est.get_params(deep=False))


@pytest.mark.parametrize("name", NAMES)
def test_get_params_round_trips_through_set_params(name, forecaster):
    est = make(name, forecaster)
    deep = est.get_params(deep=True)
    other = clone(est).set_params(**deep)
    assert other.get_params(deep=True) == deep
    shallow = est.get_params(deep=False)
    assert {k: deep[k] for k in shallow} == shallow


@pytest.mark.parametrize("name", NAMES)
def test_unfitted_estimators_raise_not_fitted(name, forecaster, data, tmp_path):
    est = make(name, forecaster)
    X = data[0]
    for method in ("predict", "predict_proba", "decision_function", "encode"):
        if hasattr(est, method):
            with pytest.raises(NotFittedError):
                getattr(est, method)(X)
    if name in ("lstm_forecaster", "lstm_rf"):
        with pytest.raises(NotFittedError):
            est.save(tmp_path / "m")
        with pytest.raises(NotFittedError):
            est.n_parameters()


@pytest.mark.parametrize("name", NAMES)
def test_clone_of_a_fitted_estimator_refits_to_the_same_model(name, forecaster, data):
    est = fit(make(name, forecaster), data)
    twin = clone(est)
    assert type(twin) is type(est) and twin is not est
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(twin))  # unfitted
    if "forecaster" in est.get_params(deep=False):
        assert twin.forecaster is est.forecaster  # the fitted input is shared, not re-created unfitted
    np.testing.assert_array_equal(outputs(fit(twin, data), data[0]), outputs(est, data[0]))


def test_forecaster_keeps_parameters_as_given_and_checks_them_in_fit(data):
    m = LstmForecaster(hidden_size="8", lr=-1.0)  # no casting, no validation in __init__
    assert m.hidden_size == "8" and m.lr == -1.0
    with pytest.raises(ParamError, match=r"pretrain\.lr.*must be > 0, got -1\.0"):
        m.fit(data[0], data[2], progress=False)
    with pytest.raises(ParamError, match=r"pretrain\.val_fraction.*\[0, 1\)"):
        LstmForecaster(val_fraction=1.0).fit(data[0], data[2], progress=False)
    with pytest.raises(ParamError, match=r"pretrain\.hidden_size"):
        LstmForecaster(hidden_size="eight").fit(data[0], data[2], progress=False)
    with pytest.raises(ParamError, match=r"pretrain\.max_epochs.*>= 1"):  # params.yaml's block, at build
        build(LstmForecaster, {"max_epochs": 0}, "pretrain")
    assert not hasattr(LstmForecaster(), "net_")


def test_detector_checks_its_settings_in_fit(forecaster, data):
    with pytest.raises(ParamError, match=r"fit\.n_estimators"):
        LstmForestDetector(forecaster, n_estimators=0).fit(data[0], data[1])
    with pytest.raises(ParamError, match=r"fit\.forecaster"):
        LstmForestDetector().fit(data[0], data[1])
    with pytest.raises(ParamError, match=r"fit\.min_samples_leaf"):
        build(LstmForestDetector, {"min_samples_leaf": 0.5}, "fit", forecaster=forecaster)


def test_forecaster_load_restores_the_fitted_attributes(forecaster, tmp_path):
    forecaster.save(tmp_path / "f")
    again = LstmForecaster.load(tmp_path / "f")
    assert again.get_params() == forecaster.get_params()
    # the history without its wall-clock seconds (not part of the model: the same training, the same bytes)
    assert again.history_ == [{k: v for k, v in r.items() if k != "seconds"} for r in forecaster.history_]
    assert again.best_val_loss_ == forecaster.best_val_loss_
    assert again.n_inputs_ == forecaster.n_inputs_ == 6


def test_detector_parameter_count_is_the_runtime_definition(forecaster, data):
    from hexfdi_runtime.parameters import detector_parameter_count

    det = fit(make("lstm_rf", forecaster), data)
    trees = [e.tree_ for e in det.forest_.estimators_]
    nodes, leaves = sum(t.node_count for t in trees), sum(t.n_leaves for t in trees)
    counts = det.parameter_counts()
    H, d = 4, 6
    assert counts["n_lstm_parameters"] == 4 * H * d + 4 * H * H + 8 * H
    assert counts["n_forest_parameters"] == 2 * (nodes - leaves) + 7 * leaves
    assert counts == detector_parameter_count(d, H, nodes, leaves, 7)
    assert det.n_parameters() == counts["n_parameters"] == counts["n_lstm_parameters"] + counts["n_forest_parameters"]


def _check(name: str):
    return getattr(ec, name)


@pytest.mark.parametrize("check", API_CHECKS)
@pytest.mark.parametrize("name", NAMES)
def test_sklearn_api_checks(name, check, forecaster):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _check(check)(type(make(name, forecaster)).__name__, make(name, forecaster))


def _chain(exc):
    while exc is not None:
        yield exc
        exc = exc.__cause__ or exc.__context__


@pytest.mark.parametrize("name", NAMES)
def test_data_checks_fail_only_on_the_window_input(name, forecaster):
    """sklearn's full check_estimator: the API checks pass; each other check either passes or
    meets the 3-D window contract (2-D or sparse X is refused), nothing else."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = ec.check_estimator(make(name, forecaster), on_fail=None)
    status = {}
    for r in results:
        status.setdefault(r["check_name"], set()).add(r["status"])
    assert all(status.get(c) == {"passed"} for c in API_CHECKS if c in status), status
    unexplained = [(r["check_name"], str(r["exception"])[:200]) for r in results if r["status"] == "failed"
                   and r["check_name"] not in SPARSE_CHECKS
                   and not any(m in str(e) for e in _chain(r["exception"]) for m in WINDOWS_ONLY)]
    assert not unexplained
