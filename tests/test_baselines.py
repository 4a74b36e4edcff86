"""Baselines (pipeline/models/baselines/): interface, toy separability, determinism, registry,
and the physics baseline on simulated motor stops."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from conftest import CALM, QUICK_SIM, merged
from sklearn.base import clone
from sklearn.metrics import balanced_accuracy_score

from pipeline.common.errors import ParamError
from pipeline.models.baselines import (
    BASELINES,
    LstmClassifierBaseline,
    RateResidualBaseline,
    SvmBaseline,
    make_baseline,
    motor_signatures,
    stratified_subsample,
)
from pipeline.models.lstm import LstmForecaster
from pipeline.sim.airframes import airframe_from_params
from pipeline.sim.config import sim_config_from_params
from pipeline.sim.scenario import draw_spec
from pipeline.sim.simulator import simulate_flights

N_CLASSES = 7
# REFERENCE.md Table 1.2: sign of (roll, pitch, yaw) angular acceleration change when motor i stops.
TABLE_1_2 = {1: (+1, 0, +1), 2: (-1, 0, -1), 3: (-1, -1, +1), 4: (+1, +1, -1), 5: (+1, -1, -1), 6: (-1, +1, +1)}

# Small but real settings, so every model trains in about a second on the toy data.
FAST = {
    "logistic_regression": {},
    "svm": {"max_train_samples": 200},
    "random_forest": {},
    "rotation_forest": {"n_estimators": 5},
    "mlp": {"epochs": 10, "batch_size": 32, "hidden": [64, 32, 32, 16]},
    "lstm_classifier": {"epochs": 30, "batch_size": 32, "lr": 0.02},
    "rate_residual": {},
}


def _toy(n_per_class: int = 50, seed: int = 0, shift: float = 2.0):
    """Normalised-looking windows (n, 4, 6): class c > 0 has channel c - 1 shifted by `shift`."""
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(N_CLASSES), n_per_class)
    X = rng.normal(size=(len(y), 4, 6)).astype(np.float32)
    for c in range(1, N_CLASSES):
        X[y == c, :, c - 1] += shift
    w = np.array([len(y) / np.sum(y == c) for c in y])
    return X, y, w


@pytest.fixture(scope="module")
def toy():
    return _toy(seed=0), _toy(seed=1)


@pytest.fixture(scope="module")
def tiny_forecaster(toy):
    (X, _, _), _ = toy
    rng = np.random.default_rng(3)
    X_next = rng.normal(size=(len(X), 6)).astype(np.float32)
    return LstmForecaster(hidden_size=8, max_epochs=1, batch_size=32, lr=1e-2, val_fraction=0.0).fit(X, X_next,
                                                                                                    progress=False)


HEXA = airframe_from_params("typhoon_h480")


def _build(name, forecaster, seed=0, **extra):
    return make_baseline(name, {**FAST[name], **extra}, forecaster=forecaster, norm_mean=[0.0] * 6,
                         norm_std=[1.0] * 6, airframe=HEXA, seed=seed)


def _toy_for(name, X, y):
    """rate_residual reads the channels physically: shift the roll/pitch/yaw rate of class c by
    its motor's signature so the toy set means the same to it."""
    if name != "rate_residual":
        return X
    X = X.copy() * 0.02
    sig = motor_signatures(HEXA.rotor_xy_m, HEXA.spin, HEXA.k_moment, HEXA.inertia_kgm2)
    for c in range(1, N_CLASSES):
        X[y == c, :, :3] += sig[c - 1]
    return X


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baseline_fits_beats_chance_and_has_sane_outputs(name, toy, tiny_forecaster):
    (X, y, w), (Xt, yt, _) = toy
    X, Xt = _toy_for(name, X, y), _toy_for(name, Xt, yt)
    model = _build(name, tiny_forecaster)
    assert model.fit(X, y, sample_weight=w) is model
    assert list(model.classes_) == list(range(N_CLASSES))
    proba = model.predict_proba(Xt)
    pred = model.predict(Xt)
    assert proba.shape == (len(Xt), N_CLASSES) and pred.shape == (len(Xt),)
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(proba >= 0)
    np.testing.assert_array_equal(pred, model.classes_[np.argmax(proba, axis=1)])  # columns follow classes_
    acc = balanced_accuracy_score(yt, pred)
    print(f"{name}: toy balanced accuracy {acc:.3f}")
    # the LSTM head sees only 8 hidden units of a forecaster trained for one epoch
    floor = 0.35 if name == "lstm_classifier" else 0.6
    assert acc > floor, f"{name}: balanced accuracy {acc:.2f} on separable toy data (chance 0.14)"
    n_par = model.n_parameters()
    assert n_par is None or n_par > 0
    again = pickle.loads(pickle.dumps(model))  # joblib/pickle round trip keeps predictions
    np.testing.assert_array_equal(again.predict(Xt), pred)


def test_baselines_work_without_weights_and_with_missing_classes(toy, tiny_forecaster):
    (X, y, _), _ = toy
    keep = y <= 3  # classes 0..3 only
    for name in ("logistic_regression", "random_forest", "rotation_forest", "mlp"):
        m = _build(name, tiny_forecaster).fit(X[keep], y[keep])
        assert list(m.classes_) == [0, 1, 2, 3]
        assert m.predict_proba(X[:5]).shape == (5, 4)


@pytest.mark.parametrize("name", ["mlp", "lstm_classifier", "random_forest", "rotation_forest", "svm"])
def test_same_seed_same_predictions(name, toy, tiny_forecaster):
    (X, y, w), (Xt, _, _) = toy
    a = _build(name, tiny_forecaster, seed=5).fit(X, y, w).predict_proba(Xt)
    b = _build(name, tiny_forecaster, seed=5).fit(X, y, w).predict_proba(Xt)
    np.testing.assert_array_equal(a, b)
    if name in ("mlp", "lstm_classifier"):
        c = _build(name, tiny_forecaster, seed=6).fit(X, y, w).predict_proba(Xt)
        assert not np.array_equal(a, c)


def test_get_params_and_clone(tiny_forecaster):
    m = _build("mlp", None)
    assert m.get_params()["hidden"] == (64, 32, 32, 16)
    assert clone(m).get_params() == m.get_params()
    lc = _build("lstm_classifier", tiny_forecaster)
    assert clone(lc).forecaster is tiny_forecaster  # the frozen forecaster is shared, not refitted
    rr = _build("rate_residual", None)
    p = rr.get_params()
    assert np.allclose(p["rotor_xy_m"], HEXA.rotor_xy_m) and p["spin"] == HEXA.spin.tolist()
    assert clone(rr).get_params()["inertia_kgm2"] == p["inertia_kgm2"]


def test_svm_subsamples_stratified_and_says_so(toy):
    (X, y, w), _ = toy
    m = SvmBaseline(max_train_samples=70).fit(X, y, w)
    assert m.n_fit_samples_ == 70
    assert m.fit_note_ == "RBF SVC fitted on 70 of 350 windows (stratified subsample)"
    idx = stratified_subsample(y, 70, 0)
    assert np.bincount(y[idx]).tolist() == [10] * N_CLASSES
    assert "on all 350" in SvmBaseline(max_train_samples=None).fit(X, y).fit_note_


def test_rotation_forest_combines_the_stages(toy):
    (X, y, w), (Xt, _, _) = toy
    m = _build("rotation_forest", None).fit(X, y, w)
    F = Xt.reshape(len(Xt), -1)
    p1 = m.detector_.predict_proba(F)
    p = m.predict_proba(Xt)
    np.testing.assert_allclose(p[:, 0], p1[:, 0])
    np.testing.assert_allclose(p[:, 1:].sum(axis=1), p1[:, 1])
    sub = make_baseline("rotation_forest", {"n_estimators": 3, "max_train_samples": 140, "max_features": "sqrt"})
    assert sub.fit(X, y, w).fit_note_ == "rotation forest fitted on 140 of 350 windows (stratified subsample)"
    assert sub.predict_proba(Xt).shape == (len(Xt), N_CLASSES)


def test_rotation_forest_predicts_what_aeon_predicts_bit_for_bit(toy):
    """The chunked predict (_rotation_proba) against aeon's own predict_proba, both stages, over
    chunk boundaries; a stage whose trees miss a class (small bootstrap) takes the remap path."""
    from pipeline.models.baselines.forests import _rotation_proba

    (X, y, w), (Xt, _, _) = toy
    m = _build("rotation_forest", None).fit(X, y, w)
    F = np.concatenate([Xt, X]).reshape(len(Xt) + len(X), -1)
    for stage in (m.detector_, m.isolator_):
        want = stage.predict_proba(F)
        for chunk in (len(F), 64, 7):
            np.testing.assert_array_equal(_rotation_proba(stage, F, chunk=chunk), want)


def test_signatures_follow_table_1_2():
    sig = motor_signatures(HEXA.rotor_xy_m, HEXA.spin, HEXA.k_moment, HEXA.inertia_kgm2)
    for motor, signs in TABLE_1_2.items():
        s = sig[motor - 1]
        got = tuple(0 if abs(v) < 1e-9 else int(np.sign(v)) for v in s)
        assert got == signs, f"M{motor}: {s}"


def test_make_baseline_rejects_unknown_names_and_keys(tiny_forecaster):
    with pytest.raises(ParamError, match="baselines.xgboost") as e:
        make_baseline("xgboost", {})
    assert "logistic_regression" in str(e.value)
    with pytest.raises(ParamError, match=r"n_trees") as e:
        make_baseline("random_forest", {"n_trees": 5})
    assert e.value.name == "baselines.random_forest"
    with pytest.raises(ParamError, match="mean"):  # injected, not a setting
        make_baseline("rate_residual", {"mean": [0] * 6}, norm_mean=[0] * 6, norm_std=[1] * 6, airframe="quad_x")
    with pytest.raises(ParamError) as e:
        make_baseline("mlp", {"epochs": 0})
    assert e.value.name == "baselines.mlp.epochs"
    with pytest.raises(ParamError, match="forecaster"):
        make_baseline("lstm_classifier", {})
    with pytest.raises(ParamError, match="norm_mean"):
        make_baseline("rate_residual", {}, airframe="typhoon_h480")
    with pytest.raises(ParamError, match="airframe"):
        make_baseline("rate_residual", {}, norm_mean=[0] * 6, norm_std=[1] * 6, airframe="octo_foo")
    rr = make_baseline("rate_residual", {"threshold_quantile": 0.99}, norm_mean=[0] * 6, norm_std=[1] * 6,
                       airframe="quad_x")
    assert rr.n_motors == 4 and rr.threshold_quantile == 0.99
    assert make_baseline("svm", {}, seed=4).seed == 4


# --------------------------------------------------------------------------- physics on simulated stops
def _windows(r, L: int = 4):
    """All windows of L steps of one flight: X (n, L, 6) raw rad/s, labels at the last step, and
    the step index each window ends at."""
    Z = np.concatenate([r.rates_rad_s, r.rates_sp_rad_s], axis=1).astype(np.float32)
    ends = np.arange(L - 1, len(Z))
    X = np.stack([Z[e - L + 1:e + 1] for e in ends])
    return X, r.label[ends].astype(int), ends


def _stop_flights(airframe: str):
    # only the first steps after onset are scored: end the flights 0.4 s after it
    cfg = sim_config_from_params(merged(QUICK_SIM, CALM, {"mission": {"post_fault_s": 0.4}}))
    af = airframe_from_params(airframe)
    specs = [draw_spec(11, i, i, af.n_motors, cfg, severity=0.0, mission="hover") for i in range(af.n_motors + 1)]
    return af, simulate_flights(specs, af, cfg, progress=False)


@pytest.mark.parametrize("airframe", ["typhoon_h480", "quad_x"])
def test_rate_residual_names_the_stopped_motor(airframe):
    af, flights = _stop_flights(airframe)
    healthy, faulty = flights[0], flights[1:]
    train = [_windows(r) for r in faulty]
    # thresholds from the faulty flights' pre-onset windows (take-off included); the healthy
    # flight is held out to check false alarms
    Xtr = np.concatenate([X[y == 0] for X, y, _ in train])
    mean, std = Xtr.reshape(-1, 6).mean(0), Xtr.reshape(-1, 6).std(0) + 1e-3
    norm = lambda X: (X - mean) / std  # noqa: E731
    for score_on in ("change", "latest"):  # the default, "latest", last: it is checked below
        model = make_baseline("rate_residual", {"score_on": score_on}, norm_mean=mean.tolist(), norm_std=std.tolist(),
                              airframe=airframe)
        model.fit(norm(Xtr), np.zeros(len(Xtr), dtype=int))
        assert list(model.classes_) == list(range(af.n_motors + 1))
        accuracy = {}
        for r, (X, y, ends) in zip(faulty, train):
            onset = int(np.searchsorted(r.t_s, r.spec.onset_s - 1e-9))
            early = (ends >= onset + 2) & (ends <= onset + 6)
            pred = model.predict(norm(X[early]))
            accuracy[r.spec.fault_motor] = float(np.mean(pred == r.spec.fault_motor))
        print(f"{airframe} rate_residual ({score_on}) accuracy 2..6 steps after a stop: {accuracy}")
        for motor, acc in accuracy.items():
            assert acc > 0.5, f"{airframe} M{motor} ({score_on}): right motor in {acc:.0%} of the early windows"
    Xh, yh, ends = _windows(healthy)
    hover = healthy.t_s[ends] >= healthy.spec.mission_start_s
    false_alarms = np.mean(model.predict(norm(Xh[hover])) != 0)
    assert false_alarms < 0.01, f"{airframe}: {false_alarms:.1%} of healthy hover windows flagged"
    proba = model.predict_proba(norm(Xh[:10]))
    assert proba.shape == (10, af.n_motors + 1) and np.all(proba.sum(axis=1) == 1)


def test_rate_residual_reads_rate_error_inputs():
    """With window.inputs rate_errors the windows hold rate - setpoint: the physics baseline takes
    its tracking error from them directly, the same numbers as from rates and setpoints."""
    from pipeline.prep.windowing import Normalizer

    rng = np.random.default_rng(3)
    X = rng.normal(0, 0.4, (50, 4, 6))
    raw, err = Normalizer.fit(X), Normalizer.fit(X, inputs="rate_errors")
    kw = dict(airframe="typhoon_h480")
    a = make_baseline("rate_residual", {}, norm_mean=raw.mean, norm_std=raw.std, **kw)
    b = make_baseline("rate_residual", {}, norm_mean=err.mean, norm_std=err.std, inputs="rate_errors", **kw)
    np.testing.assert_allclose(b.tracking_error(err.transform(X)), a.tracking_error(raw.transform(X)), atol=1e-5)
    with pytest.raises(ParamError, match="inputs"):
        make_baseline("rate_residual", {}, norm_mean=raw.mean, norm_std=raw.std, inputs="errors", **kw)


def test_rate_residual_requires_healthy_windows_and_valid_geometry():
    m = make_baseline("rate_residual", {}, norm_mean=[0] * 6, norm_std=[1] * 6, airframe="typhoon_h480")
    with pytest.raises(ValueError, match="healthy"):
        m.fit(np.zeros((5, 4, 6)), np.ones(5, dtype=int))
    bad = RateResidualBaseline(mean=[0] * 6, std=[1] * 6, rotor_xy_m=[[0, 1], [0, -1], [1, 0]], spin=[1, -1, 2],
                               inertia_kgm2=[0.01, 0.01, 0.02])
    with pytest.raises(ParamError) as e:
        bad.fit(np.zeros((5, 4, 6)), np.zeros(5, dtype=int))
    assert e.value.name == "baselines.rate_residual.spin"


def test_lstm_classifier_keeps_the_forecaster_frozen(toy, tiny_forecaster):
    (X, y, w), _ = toy
    before = {k: v.clone() for k, v in tiny_forecaster.net_.state_dict().items()}
    m = LstmClassifierBaseline(tiny_forecaster, epochs=2).fit(X, y, w)
    for k, v in tiny_forecaster.net_.state_dict().items():
        assert np.array_equal(v.numpy(), before[k].numpy())
    assert m.n_head_parameters() == 8 * 7 + 7
    assert m.n_parameters() == m.n_head_parameters() + tiny_forecaster.n_parameters()
