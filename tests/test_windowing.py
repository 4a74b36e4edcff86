"""Windowing, splits, normalisation, class weights and noise: pure functions on small frames."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.common.errors import ParamError
from pipeline.prep.augment import add_noise, channel_sigma, class_weights, noise_levels, sample_weights
from pipeline.prep.windowing import (
    Normalizer,
    from_inputs,
    input_channels,
    make_windows,
    normalize_windows,
    split_flights,
    to_inputs,
)
from pipeline.sources.table import SIGNALS


def _flight(fid: str, n: int, motor: int = 0, onset_step: int | None = None, offset: float = 0.0) -> pd.DataFrame:
    t = np.arange(n) / 50.0
    df = pd.DataFrame({"flight_id": fid, "t": t})
    for k, c in enumerate(SIGNALS):
        df[c] = (np.arange(n) * 0.01 * (k + 1) + offset).astype(np.float32)
    lab = np.zeros(n, np.int8)
    if motor:
        lab[onset_step:] = motor
    df["label"] = lab
    return df


def _meta(rows):
    return pd.DataFrame(rows, columns=["flight_id", "fault_motor"])


def test_split_is_by_flight_stratified_and_seeded():
    meta = _meta([(f"f{m}-{i}", m) for m in range(4) for i in range(10)] + [("u1", np.nan), ("u2", -1)])
    s1, s2 = split_flights(meta, 0.3, seed=1), split_flights(meta, 0.3, seed=1)
    assert s1 == s2
    assert split_flights(meta, 0.3, seed=2) != s1
    assert s1["u1"] == s1["u2"] == "unlabelled"
    for m in range(4):
        test = [f for f, v in s1.items() if f.startswith(f"f{m}-") and v == "test"]
        assert len(test) == 3  # 30 % of 10 in every fault-motor group
    with pytest.raises(ParamError, match="test_fraction"):
        split_flights(meta, 1.5)


def test_windows_never_straddle_flights_and_take_the_last_label():
    table = pd.concat([_flight("a", 10, motor=2, onset_step=6), _flight("b", 8, offset=100.0)], ignore_index=True)
    w = make_windows(table, ["a", "b"], P=3)
    assert w.X.shape == (7 + 5, 4, 6)
    a = w.flight == "a"
    # window ending at step 6 is the first labelled 2 (label of the last step)
    assert w.y[a].tolist() == [0, 0, 0, 2, 2, 2, 2]
    assert w.step[a].tolist() == list(range(3, 10))
    # every window's rows come from one flight: flight b's values are all >= 100
    assert np.all(w.X[~a] >= 100.0) and np.all(w.X[a] < 100.0)
    np.testing.assert_allclose(w.X[a][0, :, 0], [0.0, 0.01, 0.02, 0.03], atol=1e-6)
    np.testing.assert_allclose(w.X_next[a][0, 0], 0.04, atol=1e-6)
    assert not w.has_next[a][-1] and w.has_next[a][:-1].all()


def test_normaliser_is_fitted_on_train_only():
    table = pd.concat([_flight("train", 20), _flight("test", 20, offset=50.0)], ignore_index=True)
    train, test = make_windows(table, ["train"], 3), make_windows(table, ["test"], 3)
    norm = Normalizer.fit(train.X)
    flat = train.X.reshape(-1, 6).astype(np.float64)
    np.testing.assert_allclose(norm.mean, flat.mean(axis=0))
    nt = normalize_windows(test, norm)
    assert nt.X.mean() > 10  # the test flight's offset is not normalised away
    np.testing.assert_allclose(norm.inverse(norm.transform(test.X)), test.X, rtol=1e-5, atol=1e-4)


def test_rate_error_inputs_round_trip_and_are_stored():
    rng = np.random.default_rng(0)
    X = rng.normal(0, 0.5, (40, 4, 6)).astype(np.float32)
    E = to_inputs(X, "rate_errors")
    np.testing.assert_array_equal(E[..., :3], X[..., :3])
    np.testing.assert_allclose(E[..., 3:], X[..., :3].astype(np.float64) - X[..., 3:])
    np.testing.assert_allclose(from_inputs(E, "rate_errors"), X, atol=1e-6)
    np.testing.assert_array_equal(to_inputs(X, "rates_and_setpoints"), X)
    norm = Normalizer.fit(X, inputs="rate_errors")
    np.testing.assert_allclose(norm.mean, E.reshape(-1, 6).mean(0))
    np.testing.assert_allclose(norm.inverse(norm.transform(X)), X, atol=1e-5)
    d = norm.to_dict()
    assert d["inputs"] == "rate_errors" and d["channels"] == input_channels("rate_errors")
    assert d["channels"][3:] == ["roll_rate_error", "pitch_rate_error", "yaw_rate_error"]
    back = Normalizer.from_dict(d)
    np.testing.assert_array_equal(back.transform(X), norm.transform(X))
    old = {k: v for k, v in d.items() if k != "inputs"}          # a norm.json from before the option
    assert Normalizer.from_dict(old).inputs == "rates_and_setpoints"
    with pytest.raises(ParamError, match="window.inputs"):
        Normalizer.fit(X, inputs="rate_ratio")
    with pytest.raises(ParamError, match="norm.json inputs"):
        Normalizer.from_dict({**d, "inputs": "bogus"})


def test_class_weights_follow_eq_2_13():
    y = np.array([0] * 6 + [1] * 3 + [3])
    w = class_weights(y, 4)
    assert w == {0: 10 / 6, 1: 10 / 3, 3: 10.0}
    np.testing.assert_allclose(sample_weights(y, {str(k): v for k, v in w.items()})[[0, 6, 9]], [10 / 6, 10 / 3, 10])
    # weighted class totals are equal: n for every present class
    sw = sample_weights(y, w)
    assert {c: sw[y == c].sum() for c in (0, 1, 3)} == pytest.approx({0: 10, 1: 10, 3: 10})


def test_noise_level_zero_is_identity_and_sigma_is_per_channel():
    rng = np.random.default_rng(0)
    X = (rng.standard_normal((4000, 4, 6)) * np.array([1, 2, 3, 4, 5, 6])).astype(np.float32)
    sigma = channel_sigma(X)
    np.testing.assert_allclose(sigma, [1, 2, 3, 4, 5, 6], rtol=0.03)
    np.testing.assert_array_equal(add_noise(X, 0.0, sigma, rng), X)
    noisy = add_noise(X, 0.5, sigma, np.random.default_rng(1))
    np.testing.assert_allclose(channel_sigma(noisy - X), 0.5 * sigma, rtol=0.03)
    assert noise_levels(0.0, 1.8, 0.2) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8]
    with pytest.raises(ParamError):
        add_noise(X, -0.1, sigma, rng)
