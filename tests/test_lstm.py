"""The forecasting LSTM and the hybrid detector on tiny data."""

from __future__ import annotations

import numpy as np

from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster


def _sine_windows(n=400, L=4, seed=0):
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, n)
    k = np.arange(L + 1)
    seq = np.stack([np.sin(phase[:, None] + 0.3 * k * (c + 1)) for c in range(6)], axis=2).astype(np.float32)
    return seq[:, :L], seq[:, L], rng.integers(0, 20, n)


def test_shapes_and_encode():
    X, Xn, g = _sine_windows(64)
    m = LstmForecaster(hidden_size=8, max_epochs=1, batch_size=16).fit(X, Xn, g, progress=False)
    assert m.encode(X).shape == (64, 8)
    assert m.predict(X).shape == (64, 4, 6)
    assert m.n_parameters() == 4 * 8 * (6 + 8 + 2) + 8 * 6 + 6


def test_loss_falls_on_a_tiny_sequence():
    X, Xn, g = _sine_windows(400)
    m = LstmForecaster(hidden_size=16, lr=1e-2, max_epochs=8, batch_size=16, patience=10, seed=1).fit(X, Xn, g, progress=False)
    h = m.history_
    assert h[-1]["train_loss"] < 0.5 * h[0]["train_loss"]
    assert m.best_val_loss_ < h[0]["val_loss"]


def test_training_is_deterministic_and_save_load_round_trips(tmp_path):
    X, Xn, g = _sine_windows(96)
    a = LstmForecaster(hidden_size=8, max_epochs=2, batch_size=8, seed=3).fit(X, Xn, g, progress=False)
    b = LstmForecaster(hidden_size=8, max_epochs=2, batch_size=8, seed=3).fit(X, Xn, g, progress=False)
    np.testing.assert_array_equal(a.encode(X), b.encode(X))
    a.save(tmp_path / "f")
    c = LstmForecaster.load(tmp_path / "f")
    np.testing.assert_array_equal(a.encode(X), c.encode(X))
    assert c.history_ == [{k: v for k, v in r.items() if k != "seconds"} for r in a.history_]
    b.save(tmp_path / "g")                     # the same training writes the same bytes (no wall-clock time)
    for name in ("forecaster.json", "forecaster.pt"):
        assert (tmp_path / "f" / name).read_bytes() == (tmp_path / "g" / name).read_bytes()


def test_hybrid_detector_learns_separable_classes(tmp_path):
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(3), 100)
    X = rng.standard_normal((300, 4, 6)).astype(np.float32) * 0.1
    X[y == 1, :, 0] += 2.0
    X[y == 2, :, 2] -= 2.0
    f = LstmForecaster(hidden_size=8, max_epochs=1).fit(X, X[:, -1], progress=False)
    det = LstmForestDetector(f, n_estimators=10, seed=0).fit(X, y)
    assert (det.predict(X) == y).mean() > 0.95
    assert det.predict_proba(X).shape == (300, 3)
    det.save(tmp_path / "d")
    again = LstmForestDetector.load(tmp_path / "d", f)
    np.testing.assert_array_equal(again.predict_proba(X), det.predict_proba(X))
