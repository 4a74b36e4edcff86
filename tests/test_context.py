"""The flight context (causal averages over the flight) from the windows to the numpy runtime.

A small detector (LSTM hidden 8, 1 epoch; 8 trees) is trained with a context on synthetic flights
whose fault shows mostly as a lasting tracking error, exported, and the runtime must reproduce it
in batch, in a whole-flight scan and sample by sample.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import hexfdi_runtime as runtime
from hexfdi_runtime import Detector, DetectorFileError, context_features, ema_coefficient
from pipeline.common.errors import ParamError
from pipeline.models.export import export_detector
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.prep.augment import channel_sigma, flight_rows, noisy_windows
from pipeline.prep.windowing import Context, Normalizer, make_windows, normalize_windows
from pipeline.sources.table import SIGNALS

P = 3
CTX = Context(error_tau_s=(0.1, 0.5), noise_tau_s=(1.0,))
SIGNS = np.array([[0, 0, 0], [1, 0, 1], [-1, 0, -1], [-1, -1, 1], [1, 1, -1], [1, -1, -1], [-1, 1, 1]], float)


def loop_context(x: np.ndarray, error_tau_s, noise_tau_s) -> np.ndarray:
    """The definition, one sample at a time."""
    cols = []
    err = x[:, :3] - x[:, 3:]
    for tau in error_tau_s:
        a, m, rows = ema_coefficient(tau), np.zeros(3), []
        for e in err:
            m = m + a * (e - m)
            rows.append(m.copy())
        cols.append(np.array(rows).reshape(len(x), 3))
    for tau in noise_tau_s:
        a, v, rows, prev = ema_coefficient(tau), np.zeros(3), [], None
        for r in x[:, :3]:
            v = v + a * ((np.zeros(3) if prev is None else (r - prev) ** 2) - v)
            prev = r
            rows.append(np.sqrt(v))
        cols.append(np.array(rows).reshape(len(x), 3))
    return np.hstack(cols) if cols else np.zeros((len(x), 0))


@pytest.mark.parametrize("n", [1, 5, 127, 128, 129, 1000])
def test_context_features_follow_the_definition(n):
    x = np.random.default_rng(n).normal(0, 0.5, (n, 6))
    got = context_features(x, (0.1, 2.0), (1.0,))
    assert got.shape == (n, 9)
    np.testing.assert_allclose(got, loop_context(x, (0.1, 2.0), (1.0,)), rtol=0, atol=1e-12)


def test_context_is_causal_and_in_rad_s():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.3, (700, 6))
    full = context_features(x, (0.5,), (1.0,))
    np.testing.assert_allclose(context_features(x[:333], (0.5,), (1.0,)), full[:333], rtol=0, atol=1e-12)
    # a constant 0.2 rad/s roll error: the 0.5 s average reaches 1 - exp(-t / 0.5) of it
    step = np.zeros((200, 6))
    step[:, 0] = 0.2
    c = context_features(step, (0.5,), (1.0,))
    t_s = (np.arange(200) + 1) * 0.02
    np.testing.assert_allclose(c[:, 0], 0.2 * (1 - np.exp(-t_s / 0.5)), rtol=1e-9)
    assert np.all(c[:, 1:3] == 0) and np.all(c[:, 3:] == 0)   # no other error, constant rates: no noise
    with pytest.raises(ValueError, match=r"\(n, 6\)"):
        context_features(np.zeros((5, 4)), (0.5,))


def test_context_params_are_checked():
    assert Context.from_params(None).n_features == 0
    c = Context.from_params({"error_tau_s": [0.1, 2], "noise_tau_s": [1.0]})
    assert c.n_features == 9 and c.names[0] == "roll_error_ema_0.1s" and c.names[-1] == "yaw_noise_1s"
    assert Context.of_norm({"context": c.to_dict()}) == c and Context.of_norm({}) == Context()
    with pytest.raises(ParamError, match="window.context.error_tau_s"):
        Context.from_params({"error_tau_s": [0.0]})
    with pytest.raises(ParamError, match="window.context.noise_tau_s"):
        Context.from_params({"noise_tau_s": "1.0"})
    with pytest.raises(ParamError, match="unknown keys"):
        Context.from_params({"tau": [1.0]})


def synthetic_flight(n: int, motor: int, onset: int, seed: int) -> np.ndarray:
    """(n, 6): rates track random-walk setpoints with noise; after onset a small lasting error
    with the motor's sign pattern (too small to see in one window, clear in the averages)."""
    rng = np.random.default_rng(seed)
    sp = rng.normal(0, 0.05, (n, 3)).cumsum(axis=0)
    bias = (np.arange(n) >= onset)[:, None] * 0.08 * SIGNS[motor]
    rate = sp + rng.normal(0, 0.15, (n, 3)) + bias
    return np.concatenate([rate, sp], axis=1).astype(np.float32)


def flight_table(n_flights: int, seed: int) -> pd.DataFrame:
    parts = []
    for i in range(n_flights):
        motor = i % 7
        n, onset = 300, 120
        sig = synthetic_flight(n, motor, onset if motor else n, seed * 1000 + i)
        df = pd.DataFrame(sig, columns=SIGNALS)
        df.insert(0, "t", np.arange(n) * 0.02)
        df.insert(0, "flight_id", f"f{seed}-{i:03d}")
        df["label"] = np.where(np.arange(n) >= onset, motor, 0).astype(np.int8)
        parts.append(df)
    return pd.concat(parts, ignore_index=True)


def test_windows_carry_the_flight_context_at_their_last_step():
    table = flight_table(3, seed=9)
    w = make_windows(table, ["f9-001", "f9-002"], P, CTX)
    assert w.C.shape == (len(w), CTX.n_features) and w.C.dtype == np.float32
    g = table[table.flight_id == "f9-002"]
    full = context_features(g[SIGNALS].to_numpy(np.float32), CTX.error_tau_s, CTX.noise_tau_s).astype(np.float32)
    sel = w.flight == "f9-002"
    np.testing.assert_array_equal(w.C[sel], full[w.step[sel]])
    assert make_windows(table, ["f9-001"], P).C.shape == (300 - P, 0)     # no context: none
    sub = w.subset(w.y > 0)
    assert sub.C.shape == (len(sub), CTX.n_features)


def test_noise_is_added_to_rows_and_the_context_follows_it():
    table = flight_table(4, seed=3)
    w = make_windows(table, sorted(table.flight_id.unique()), P, CTX)
    norm = Normalizer.fit(w.X)
    wn = normalize_windows(w, norm)
    assert [len(i) for i, _ in flight_rows(wn)] == [300 - P] * 4
    sigma = channel_sigma(wn.X)
    same = noisy_windows(wn, 0.0, sigma, np.random.default_rng(0), norm, CTX)
    np.testing.assert_array_equal(same.X, wn.X)
    np.testing.assert_array_equal(same.C, wn.C)
    noisy = noisy_windows(wn, 0.5, sigma, np.random.default_rng(0), norm, CTX)
    np.testing.assert_array_equal(noisy.X[1:300 - P, :-1], noisy.X[:300 - P - 1, 1:])   # rows shared by windows
    np.testing.assert_array_equal(noisy.X_next[:300 - P - 1], noisy.X[1:300 - P, -1])
    assert not np.allclose(noisy.X, wn.X)
    rows = np.concatenate([noisy.X[0], noisy.X[1:300 - P, -1]])
    expect = CTX.features(norm.inverse(rows))[P:]
    np.testing.assert_allclose(noisy.C[:300 - P], expect, rtol=0, atol=1e-6)
    assert np.abs(noisy.C[:, 6:] - wn.C[:, 6:]).mean() > 0.01   # the noise level rose


@pytest.fixture(scope="module")
def context_detector(tmp_path_factory):
    train = flight_table(42, seed=1)
    w = make_windows(train, sorted(train.flight_id.unique()), P, CTX)
    norm = Normalizer.fit(w.X, inputs="rate_errors")
    wn = normalize_windows(w, norm)
    fc = LstmForecaster(hidden_size=8, max_epochs=1, batch_size=256, lr=2e-3, seed=0, threads=1)
    fc.fit(wn.X[wn.has_next], wn.X_next[wn.has_next], progress=False)
    counts = np.bincount(w.y, minlength=7)
    det = LstmForestDetector(fc, n_estimators=8, min_samples_leaf=3, seed=0, n_jobs=1)
    det.fit(wn.X, w.y, sample_weight=(len(w.y) / counts)[w.y], context=wn.C)
    path = tmp_path_factory.mktemp("ctx") / "detector.npz"
    summary = export_detector(det, norm, P, "typhoon_h480", 6, path, alarm={"k": 3}, context=CTX,
                              check_windows=wn.X[:300], check_context=wn.C[:300])
    test = flight_table(14, seed=2)
    return {"det": det, "norm": norm, "path": path, "summary": summary, "rt": Detector.load(path), "test": test,
            "tw": make_windows(test, sorted(test.flight_id.unique()), P, CTX)}


def test_the_context_helps_on_lasting_errors(context_detector):
    det, norm, tw = context_detector["det"], context_detector["norm"], context_detector["tw"]
    assert det.n_context_ == CTX.n_features
    used = np.bincount(np.concatenate([t.tree_.feature[t.tree_.feature >= 0] for t in det.forest_.estimators_]),
                       minlength=det.forest_.n_features_in_)
    assert used[-CTX.n_features:].sum() > 0                         # the forest splits on the context
    acc = np.mean(det.predict(normalize_windows(tw, norm).X, tw.C) == tw.y)
    assert acc > 0.8, acc
    with pytest.raises(ValueError, match="9 context columns, got 0"):
        det.predict_proba(normalize_windows(tw, norm).X)


def test_runtime_reproduces_the_context_detector(context_detector):
    c = context_detector
    rt, det, norm, tw = c["rt"], c["det"], c["norm"], c["tw"]
    assert rt.n_context == 9 and rt.context_error_tau_s == (0.1, 0.5) and rt.summary()["context_noise_tau_s"] == [1.0]
    assert c["summary"]["parity_class_agreement"] >= 0.99
    ref = det.predict_proba(normalize_windows(tw, norm).X, tw.C)
    got = rt.predict_proba(tw.X, context=tw.C)
    assert np.mean(got.argmax(1) == ref.argmax(1)) >= 0.999
    assert np.mean(np.abs(got - ref).max(axis=1) <= 1e-5) >= 0.999
    with pytest.raises(ValueError, match="flight context"):
        rt.predict_proba(tw.X)
    with pytest.raises(ValueError, match=r"context must be"):
        rt.predict_proba(tw.X, context=tw.C[:, :3])


def test_scan_stream_and_batch_agree_with_a_context(context_detector):
    rt, test = context_detector["rt"], context_detector["test"]
    for fid in ("f2-003", "f2-007"):
        sig = test[test.flight_id == fid][SIGNALS].to_numpy(np.float64)
        np.testing.assert_array_equal(rt.context(sig), CTX.features(sig))
        batch = rt.predict_proba(runtime.sliding_windows(sig, P), context=rt.context(sig)[P:])
        scan = rt.scan_arrays(sig)
        np.testing.assert_array_equal(scan.cls, rt.classes_[batch.argmax(1)])
        rt.reset()
        verdicts = [rt.update(s) for s in sig]
        cls = np.array([v.cls for v in verdicts[P:]])
        np.testing.assert_array_equal(cls, scan.cls)
        np.testing.assert_allclose([v.probability for v in verdicts[P:]], scan.probability, atol=1e-9)
        assert verdicts[-1].alarm == scan.alarm
        settled = rt.scan_arrays(sig, exact_probability=False)
        np.testing.assert_array_equal(settled.cls, scan.cls)
        assert settled.alarm_step == scan.alarm_step
    rt.reset()


def test_a_bad_context_entry_is_refused(context_detector, tmp_path):
    arrays = dict(np.load(context_detector["path"]))
    for bad in (np.array([0.1, -1.0]), np.array([[0.5]]), np.array([np.nan])):
        with pytest.raises(DetectorFileError, match="context_error_tau_s must be"):
            Detector({**arrays, "context_error_tau_s": bad})
    no_ctx = {k: v for k, v in arrays.items() if not k.startswith("context_")}
    with pytest.raises(DetectorFileError, match="forest_feature must index the 14 features"):
        Detector(no_ctx)


def test_a_forked_scan_keeps_the_whole_flight_context(context_detector):
    rt, test = context_detector["rt"], context_detector["test"]
    sig = np.tile(test[SIGNALS].to_numpy(np.float64), (11, 1))[:45000]
    one = rt.scan_arrays(sig, exact_probability=False, workers=1)
    two = rt.scan_arrays(sig, exact_probability=False, workers=2)
    np.testing.assert_array_equal(two.cls, one.cls)
    assert two.alarm_step == one.alarm_step


def test_the_mlflow_model_takes_the_context_or_makes_it_from_the_windows_history(context_detector):
    from pipeline.models.pyfunc import DetectorPyfunc

    c = context_detector
    model = DetectorPyfunc()
    model.normalizer, model.context, model.window_length, model.detector = c["norm"], CTX, P + 1, c["det"]
    sig = c["test"][c["test"].flight_id == "f2-004"][SIGNALS].to_numpy(np.float32)
    long = runtime.sliding_windows(sig, 99)                            # 100 steps of history each
    own = np.stack([CTX.features(w)[-1] for w in long])
    expect = c["det"].predict_proba(c["norm"].transform(long[:, -(P + 1):]), own)
    np.testing.assert_array_equal(model.predict_proba(long), expect)
    full = CTX.features(sig)[99:]                                      # the true flight context
    np.testing.assert_array_equal(model.predict_proba({"windows": long, "context": full}),
                                  c["det"].predict_proba(c["norm"].transform(long[:, -(P + 1):]), full))
    assert model.predict(None, {"windows": long, "context": full}).shape == (len(long),)
