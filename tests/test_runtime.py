"""The numpy-only runtime (the hexfdi_runtime package) and the exporter (pipeline/models/export.py).

A small real detector (LSTM hidden 16, 2 epochs; 10 class-weighted trees; 7 classes) is trained
on synthetic windows, exported, and the runtime must reproduce its predict_proba; a hand-built
file with a one-split-per-class tree drives the alarm rule step by step.
"""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import hexfdi_runtime as runtime
from hexfdi_runtime import Detector, DetectorFileError, alarm, detector_file, forest, sliding_windows
from pipeline.models.export import export_detector, write_npz
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.prep.windowing import Normalizer

RUNTIME_DIR = Path(runtime.__file__).resolve().parent
P = 3
# Table 1.2 signs (roll, pitch, yaw) of the rate change when motor i stops; row 0 healthy
SIGNS = np.array([[0, 0, 0], [1, 0, 1], [-1, 0, -1], [-1, -1, 1], [1, 1, -1], [1, -1, -1], [-1, 1, 1]], float)


def synthetic_windows(n: int, seed: int):
    """Raw windows (n, P+1, 6) in rad/s, the step after each, labels 0..6 (40 % healthy)."""
    rng = np.random.default_rng(seed)
    y = rng.choice(7, size=n, p=[0.4] + [0.1] * 6)
    L = P + 2
    sp = rng.normal(0, 0.3, (n, 1, 3)) + rng.normal(0, 0.05, (n, L, 3)).cumsum(axis=1)
    ramp = np.arange(L)[None, :, None] * 0.08 * rng.uniform(0.3, 1.5, (n, 1, 1))
    rate = sp + rng.normal(0, 0.1, (n, L, 3)) + SIGNS[y][:, None, :] * ramp
    seq = np.concatenate([rate, sp], axis=2).astype(np.float32)
    return seq[:, :-1], seq[:, -1], y


def synthetic_flight(n: int, motor: int, onset: int, seed: int) -> np.ndarray:
    """A continuous (n, 6) sequence: rates track random-walk setpoints, then drift after onset."""
    rng = np.random.default_rng(seed)
    sp = rng.normal(0, 0.05, (n, 3)).cumsum(axis=0)
    drift = np.clip(np.arange(n) - onset, 0, None)[:, None] * 0.08 * SIGNS[motor]
    rate = sp + rng.normal(0, 0.1, (n, 3)) + drift
    return np.concatenate([rate, sp], axis=1).astype(np.float32)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    X, X_next, y = synthetic_windows(6000, seed=0)
    Xt, _, yt = synthetic_windows(2000, seed=1)
    norm = Normalizer.fit(X)
    fc = LstmForecaster(hidden_size=16, max_epochs=2, batch_size=64, patience=5, seed=0, threads=1)
    fc.fit(norm.transform(X), norm.transform(X_next), progress=False)
    counts = np.bincount(y, minlength=7)
    weight = (len(y) / counts)[y]  # w_c = n / n_c (Eq. 2.13)
    det = LstmForestDetector(fc, n_estimators=10, seed=0, n_jobs=1).fit(norm.transform(X), y, sample_weight=weight)
    path = tmp_path_factory.mktemp("export") / "detector.npz"
    summary = export_detector(det, norm, P, "typhoon_h480", 6, path, alarm={"k": 3},
                              check_windows=norm.transform(Xt[:200]))
    return {"det": det, "norm": norm, "path": path, "summary": summary, "Xt": Xt, "yt": yt,
            "rt": Detector.load(path)}


# ------------------------------------------------------------------------------ hand-built file
def toy_arrays(H: int = 2, leaf_motor2=(0, 0, 0.8, 0.2, 0, 0, 0), alarm_k: int = 3, min_p: float = 0.0) -> dict:
    """A valid detector whose one tree looks only at X_T[roll_rate] (normaliser mean 0, std 1):
    <= 0.5 healthy; (0.5, 1.5] motor 2 (with probability leaf_motor2[2]); > 1.5 motor 3."""
    rng = np.random.default_rng(0)
    C = 7
    f = H  # the first X_T feature, roll_rate
    return {
        "format": np.array(runtime.FORMAT), "format_version": np.array(runtime.FORMAT_VERSION),
        "airframe": np.array("typhoon_h480"), "n_motors": np.array(6), "P": np.array(P),
        "channels": np.array(["roll_rate", "pitch_rate", "yaw_rate", "roll_rate_sp", "pitch_rate_sp", "yaw_rate_sp"]),
        "class_labels": np.arange(C), "class_names": np.array(["healthy"] + [f"motor_{i}" for i in range(1, C)]),
        "norm_mean": np.zeros(6), "norm_std": np.ones(6),
        "lstm_weight_ih": rng.normal(size=(4 * H, 6)).astype(np.float32),
        "lstm_weight_hh": rng.normal(size=(4 * H, H)).astype(np.float32),
        "lstm_bias_ih": np.zeros(4 * H, np.float32), "lstm_bias_hh": np.zeros(4 * H, np.float32),
        "forest_node_offsets": np.array([0, 5]),
        "forest_children_left": np.array([1, -1, 3, -1, -1], np.int32),
        "forest_children_right": np.array([2, -1, 4, -1, -1], np.int32),
        "forest_feature": np.array([f, -2, f, -2, -2], np.int32),
        "forest_threshold": np.array([0.5, -2, 1.5, -2, -2]),
        "forest_leaf_offsets": np.array([0, 3]),
        "forest_leaf_value": np.array([np.eye(C)[0], leaf_motor2, np.eye(C)[3]], float),
        "forest_mean_depth": np.array([1.5]),
        "alarm_rule": np.array("consecutive"), "alarm_k": np.array(alarm_k),
        "alarm_min_probability": np.array(min_p),
    }


def sample(roll: float) -> list[float]:
    return [roll, 0.0, 0.0, 0.0, 0.0, 0.0]


HEALTHY, M2, M3 = sample(0.0), sample(1.0), sample(2.0)


# ------------------------------------------------------------------------------------- parity
def test_batch_parity_with_torch_and_sklearn(trained):
    det, norm, rt, Xt = trained["det"], trained["norm"], trained["rt"], trained["Xt"]
    ref = det.predict_proba(norm.transform(Xt))
    got = rt.predict_proba(Xt)  # raw rad/s: the runtime normalises itself
    assert got.shape == ref.shape == (2000, 7)
    diff = np.abs(got - ref).max(axis=1)
    agree = np.mean(got.argmax(1) == ref.argmax(1))
    print(f"parity: max abs proba diff {diff.max():.3g}, class agreement {agree:.4%}")
    assert agree >= 0.999
    assert np.mean(diff <= 1e-5) >= 0.999
    np.testing.assert_array_equal(rt.predict(Xt)[diff <= 1e-5], det.predict(norm.transform(Xt))[diff <= 1e-5])
    np.testing.assert_array_equal(rt.predict_proba(norm.transform(Xt), normalized=True), got)
    # the LSTM feature itself, float32 numpy vs float32 torch
    h_ref = det.features(norm.transform(Xt))
    np.testing.assert_allclose(rt.features(Xt), h_ref, atol=1e-5, rtol=0)
    # the exporter's own check on 200 windows
    assert trained["summary"]["parity_class_agreement"] >= 0.995


def test_streaming_matches_batch_on_sliding_windows(trained):
    rt = trained["rt"]
    seq = np.concatenate([synthetic_flight(250, motor=4, onset=120, seed=3),
                          synthetic_flight(150, motor=0, onset=0, seed=4)])
    batch = rt.predict_proba(sliding_windows(seq, P))
    rt.reset()
    verdicts = [rt.update(s) for s in seq]
    assert [v.warming_up for v in verdicts[:P + 1]] == [True] * P + [False]
    assert all(v.cls == -1 for v in verdicts[:P])
    cls = np.array([v.cls for v in verdicts[P:]])
    prob = np.array([v.probability for v in verdicts[P:]])
    ref_cls = rt.classes_[batch.argmax(1)]
    assert np.mean(cls == ref_cls) >= 0.999
    np.testing.assert_allclose(prob[cls == ref_cls], batch.max(1)[cls == ref_cls], atol=1e-6)
    np.testing.assert_allclose(rt.last_proba, batch[-1], atol=1e-6)
    # scan() = a fresh stream of update() calls
    assert [(v.step, v.cls, v.alarm, v.alarm_motor, v.alarm_step) for v in rt.scan(seq)] == \
        [(v.step, v.cls, v.alarm, v.alarm_motor, v.alarm_step) for v in verdicts]
    # a stream after reset() repeats itself; lists and float64 samples work too
    rt.reset()
    again = [rt.update(s.astype(np.float64).tolist()) for s in seq[:50]]
    assert [v.cls for v in again] == [v.cls for v in verdicts[:50]]


def test_batch_result_does_not_depend_on_blocks_or_threads(trained):
    rt, Xt = trained["rt"], trained["Xt"]
    one = rt.predict_proba(Xt, chunk=2000, threads=1)
    np.testing.assert_array_equal(rt.predict_proba(Xt, chunk=300, threads=2), one)
    np.testing.assert_array_equal(rt.predict_proba(Xt, chunk=7, threads=3), one)
    # up to forest._SMALL_BATCH windows the forest is the generated Python one: the same numbers
    for i in range(0, 40, 5):
        np.testing.assert_array_equal(rt.predict_proba(Xt[i:i + 5]), one[i:i + 5])


def test_generated_forest_source_matches_the_tuple_walk(trained, monkeypatch):
    """The streaming forest is generated Python; deep trees fall back to walking tuples. Both give
    the batch path's exact sums on the same features."""
    rt, Xt = trained["rt"], trained["Xt"]
    F = rt.features(Xt[:300])
    batch = rt.forest.proba(np.ascontiguousarray(F.T)) * rt.n_trees
    monkeypatch.setattr(forest, "_MAX_SOURCE_DEPTH", 1)
    walked = Detector.load(trained["path"])
    for f, ref in zip(F, batch):
        row = f.tolist()
        assert rt.forest.one(row) == ref.tolist()
        assert walked.forest.one(row) == ref.tolist()


def test_node_by_node_walk_gives_the_level_walks_leaves(trained, monkeypatch):
    """Big batches walk each tree node by node (forest._tree_leaves_split), small ones level by
    level (forest._tree_leaves): the same leaf for every window and tree, so the same sums."""
    rt, Xt = trained["rt"], trained["Xt"]
    FT = np.ascontiguousarray(rt.features(Xt[:2000]).T)
    n = FT.shape[1]
    flat, rows = np.ascontiguousarray(FT.T).ravel(), np.arange(n)
    lists = [tuple(a.tolist() for a in tree) for tree in rt.forest.trees]
    for tree, as_lists in zip(rt.forest.trees, lists):
        by_level = forest._tree_leaves(tree, flat, rows * FT.shape[0], np.empty(n, np.intp))
        by_node = np.full(n, -1, np.intp)
        forest._tree_leaves_split(as_lists, FT, rows, by_node)
        np.testing.assert_array_equal(by_node, by_level)
        some = rows[::3]                                   # a sorted subset, the rest untouched
        part = np.full(n, -1, np.intp)
        forest._tree_leaves_split(as_lists, FT, some, part)
        np.testing.assert_array_equal(part[some], by_level[some])
        assert np.all(part[np.setdiff1d(rows, some)] == -1)
    level = rt.forest.proba(FT)
    monkeypatch.setattr(forest, "_SPLIT_WALK_MIN", 1)
    np.testing.assert_array_equal(rt.forest.proba(FT), level)
    k, p = rt.forest.settle(FT, 0.0)
    np.testing.assert_array_equal(k, level.argmax(1))


def test_fast_scan_settles_classes_exactly_and_splits_between_processes(trained):
    """scan_arrays' fast paths give the classes and the alarm of the exact batch path: early
    settling of the forest (probabilities become lower bounds), and forked workers."""
    rt = trained["rt"]
    seq = np.concatenate([synthetic_flight(25000, motor=0, onset=0, seed=7),
                          synthetic_flight(20000, motor=5, onset=15000, seed=8)])
    exact = rt.scan_arrays(seq)
    ref = rt.predict_proba(sliding_windows(seq, P))
    np.testing.assert_array_equal(exact.cls, rt.classes_[ref.argmax(1)])
    np.testing.assert_allclose(exact.probability, ref.max(1), atol=1e-12)
    for kw in ({"exact_probability": False}, {"workers": 2}, {"exact_probability": False, "workers": 2}):
        fast = rt.scan_arrays(seq, **kw)
        np.testing.assert_array_equal(fast.cls, exact.cls)
        np.testing.assert_array_equal(fast.run, exact.run)
        assert (fast.alarm_step, fast.alarm_motor) == (exact.alarm_step, exact.alarm_motor)
        assert np.all(fast.probability <= exact.probability + 1e-12)
        if exact.alarm:
            j = exact.alarm_step - P
            assert fast.probability[j] == pytest.approx(exact.probability[j], abs=1e-12)
    # with a probability floor the settled windows stay on the right side of it
    strict = Detector.load(trained["path"], alarm={"k": 3, "min_probability": 0.7})
    a, b = strict.scan_arrays(seq), strict.scan_arrays(seq, exact_probability=False)
    np.testing.assert_array_equal(a.run, b.run)
    assert (a.alarm_step, a.alarm_motor) == (b.alarm_step, b.alarm_motor)


def test_vectorised_alarm_rule_equals_the_streaming_latch():
    rng = np.random.default_rng(5)
    for _ in range(50):
        n = int(rng.integers(0, 40))
        cls = rng.choice([0, 0, 1, 2], size=n)
        prob = rng.uniform(0.3, 1.0, size=n)
        k, min_p = int(rng.integers(1, 4)), float(rng.choice([0.0, 0.6]))
        latch = alarm.AlarmLatch(k, min_p)
        ref = [latch.verdict(j, int(c), float(p)) for j, (c, p) in enumerate(zip(cls, prob))]
        run, first = runtime.alarm_runs(cls, prob, k, min_p)
        assert run.tolist() == [v.run for v in ref]
        assert first == next((v.alarm_step for v in ref if v.alarm), -1)


# --------------------------------------------------------------------------------------- alarm
def test_alarm_latches_after_k_consecutive_same_motor_windows():
    rt = Detector(toy_arrays(alarm_k=3), source="toy")
    warm = [rt.update(HEALTHY) for _ in range(P)]
    assert all(v.warming_up and not v.alarm for v in warm)
    seq = [M2, M2, HEALTHY, M2, M2, M2, M3, HEALTHY]
    v = [rt.update(s) for s in seq]
    assert [x.cls for x in v] == [2, 2, 0, 2, 2, 2, 3, 0]
    assert [x.run for x in v] == [1, 2, 0, 1, 2, 3, 1, 0]
    assert [x.alarm for x in v] == [False] * 5 + [True] * 3
    latched = v[5]
    assert (latched.alarm_motor, latched.alarm_step, latched.steps_since_alarm, latched.step) == (2, P + 5, 0, P + 5)
    assert latched.probability == pytest.approx(0.8)
    assert (v[6].alarm_motor, v[6].motor, v[6].steps_since_alarm) == (2, 3, 1)  # stays latched on motor 2
    rt.reset()
    after = [rt.update(s) for s in [M2] * (P + 2)]
    assert not any(x.alarm for x in after) and after[-1].run == 2


def test_alarm_run_restarts_when_the_motor_changes_and_respects_min_probability():
    rt = Detector(toy_arrays(alarm_k=3), source="toy")
    v = [rt.update(s) for s in [HEALTHY] * P + [M2, M2, M3, M3, M3]][P:]
    assert [x.alarm for x in v] == [False] * 4 + [True] and v[-1].alarm_motor == 3
    strict = Detector(toy_arrays(alarm_k=3, min_p=0.9), source="toy")
    v = [strict.update(s) for s in [M2] * 12]
    assert not any(x.alarm for x in v) and all(x.run == 0 for x in v)
    v = [strict.update(s) for s in [M3] * 3]
    assert v[-1].alarm and v[-1].alarm_motor == 3


def test_alarm_override_at_load(tmp_path):
    path = tmp_path / "toy.npz"
    write_npz(path, toy_arrays(alarm_k=3))
    rt = Detector.load(path, alarm={"k": 1})
    assert rt.alarm_config == {"rule": "consecutive", "k": 1, "min_probability": 0.0, "startup_s": 0.0}
    v = [rt.update(s) for s in [HEALTHY] * P + [M2]]
    assert v[-1].alarm and v[-1].alarm_step == P
    with pytest.raises(ValueError, match="alarm"):
        Detector.load(path, alarm={"k": 0})
    with pytest.raises(ValueError, match="unknown"):
        Detector.load(path, alarm={"window": 3})


def test_startup_hold_delays_the_alarm_the_same_in_stream_scan_and_metrics(tmp_path):
    """alarm.startup_s: windows ending in the first startup_s of a sequence name no motor for the
    rule, in the streaming detector, the batch scan and the evaluation's latch_alarm alike."""
    from pipeline.evaluation.metrics import alarm_startup_steps, latch_alarm

    path = tmp_path / "toy.npz"
    write_npz(path, toy_arrays(alarm_k=3))
    hold = Detector.load(path, alarm={"startup_s": 0.2})            # 10 samples at 50 Hz
    assert hold.startup_steps == 10 == alarm_startup_steps({"startup_s": 0.2})
    seq = [M2] * 20                                                  # names motor 2 from the first window
    v = [hold.update(s) for s in seq]
    first = next(x for x in v if x.alarm)
    assert first.alarm_step == 10 + 3 - 1                            # k = 3 windows from step 10 on
    assert all(x.run == 0 for x in v[:10])
    scan = hold.scan_arrays(np.array(seq), exact_probability=True)
    assert scan.alarm_step == first.alarm_step
    assert [x.run for x in v[P:]] == scan.run.tolist()
    steps = np.arange(P, len(seq))
    i, motor = latch_alarm(scan.cls, scan.probability, steps, 3, 0.0, startup_steps=10)
    assert steps[i] == first.alarm_step and motor == 2
    none = Detector.load(path)
    assert none.alarm_config["startup_s"] == 0.0 and none.scan_arrays(np.array(seq)).alarm_step == P + 2
    with pytest.raises(ValueError, match="startup_s"):
        Detector.load(path, alarm={"startup_s": -1.0})
    for bad in (np.array("soon"), np.array([1.0, 2.0]), np.array(99.0)):      # a damaged file says so
        with pytest.raises(runtime.DetectorFileError, match="alarm_startup_s"):
            Detector({**toy_arrays(alarm_k=3), "alarm_startup_s": bad}, source="toy")


def test_rate_error_inputs_in_batch_stream_and_scan(tmp_path):
    """input_transform "rate_errors": channels 3..5 are rate - setpoint before normalising. The toy
    tree reads X_T[roll_rate_error]: a roll rate of 1 rad/s is a fault when its setpoint is 0 and
    healthy when the setpoint is 1 rad/s too."""
    arrays = toy_arrays(alarm_k=2)
    arrays["input_transform"] = np.array("rate_errors")
    arrays["forest_feature"] = np.array([2 + 3, -2, 2 + 3, -2, -2], np.int32)   # H + 3: roll error
    path = tmp_path / "errors.npz"
    write_npz(path, arrays)
    rt = Detector.load(path)
    assert rt.input_transform == "rate_errors" and rt.summary()["input_transform"] == "rate_errors"
    from pipeline.prep.windowing import INPUTS
    assert runtime.INPUT_TRANSFORMS == INPUTS          # the runtime's copy (it imports numpy only)
    tracking, failing = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    w = np.array([[tracking] * (P + 1), [tracking] * P + [failing]])
    assert rt.predict(w).tolist() == [0, 2]
    seq = np.array([tracking] * 6 + [failing] * 3)
    v = [rt.update(x) for x in seq]
    assert [x.cls for x in v[P:]] == [0, 0, 0, 2, 2, 2] and v[-2].alarm and v[-2].alarm_step == 7
    scan = rt.scan_arrays(seq)
    assert scan.cls.tolist() == [0, 0, 0, 2, 2, 2] and scan.alarm_step == 7
    # the same file without the transform reads the setpoint itself as channel 3
    del arrays["input_transform"]
    write_npz(tmp_path / "raw.npz", arrays)
    assert Detector.load(tmp_path / "raw.npz").predict(w).tolist() == [2, 0]


def test_rate_error_detector_keeps_parity_with_the_reference(tmp_path):
    """A detector trained on rate-error inputs: the runtime (given raw samples) reproduces the
    torch + sklearn model on the Normalizer's inputs."""
    X, X_next, y = synthetic_windows(3000, seed=5)
    Xt, _, _ = synthetic_windows(600, seed=6)
    norm = Normalizer.fit(X, inputs="rate_errors")
    fc = LstmForecaster(hidden_size=8, max_epochs=1, batch_size=64, seed=0, threads=1)
    fc.fit(norm.transform(X), norm.transform(X_next), progress=False)
    det = LstmForestDetector(fc, n_estimators=5, seed=0, n_jobs=1).fit(norm.transform(X), y)
    path = tmp_path / "detector.npz"
    export_detector(det, norm, P, "typhoon_h480", 6, path, check_windows=norm.transform(Xt[:100]))
    rt = Detector.load(path)
    ref = det.predict_proba(norm.transform(Xt))
    got = rt.predict_proba(Xt)
    assert np.mean(got.argmax(1) == ref.argmax(1)) >= 0.999
    assert np.mean(np.abs(got - ref).max(1) <= 1e-5) >= 0.999
    seq = synthetic_flight(200, motor=2, onset=100, seed=9)
    rt.reset()
    stream = [rt.update(x).cls for x in seq][P:]
    assert np.mean(np.array(stream) == rt.predict(sliding_windows(seq, P))) >= 0.99


# --------------------------------------------------------------------------------- bad inputs
def test_bad_files_raise_value_error_naming_the_file(tmp_path, trained):
    good = trained["path"].read_bytes()
    cases = {}
    wrong = toy_arrays()
    wrong["format_version"] = np.array(runtime.FORMAT_VERSION + 1)
    cases["version.npz"] = (wrong, "format_version 2 is not supported")
    missing = toy_arrays()
    del missing["forest_threshold"]
    cases["missing.npz"] = (missing, "missing entry 'forest_threshold'")
    shapes = toy_arrays()
    shapes["lstm_weight_hh"] = np.zeros((8, 3), np.float32)
    cases["shapes.npz"] = (shapes, "LSTM weights have shapes")
    cycle = toy_arrays()
    cycle["forest_children_left"] = np.array([1, -1, 0, -1, -1], np.int32)
    cases["cycle.npz"] = (cycle, "children indices")
    foreign = toy_arrays()
    foreign["format"] = np.array("something-else")
    cases["foreign.npz"] = (foreign, "format is")
    transform = toy_arrays()
    transform["input_transform"] = np.array("rate_ratios")
    cases["transform.npz"] = (transform, "input_transform must be one of")
    for name, (arrays, message) in cases.items():
        write_npz(tmp_path / name, arrays)
        with pytest.raises(DetectorFileError, match=message) as e:
            Detector.load(tmp_path / name)
        assert str(tmp_path / name) in str(e.value) and isinstance(e.value, ValueError)
    (tmp_path / "truncated.npz").write_bytes(good[: len(good) // 2])
    (tmp_path / "garbage.npz").write_bytes(b"this is not a detector" * 10)
    np.savez(tmp_path / "pickled.npz", meta=np.array([{"a": 1}], dtype=object))
    for name, message in [("truncated.npz", "truncated or corrupt"), ("garbage.npz", "not"),
                          ("pickled.npz", "object")]:
        with pytest.raises(ValueError, match=message) as e:
            Detector.load(tmp_path / name)
        assert str(tmp_path / name) in str(e.value)
    with pytest.raises(FileNotFoundError, match="nowhere.npz"):
        Detector.load(tmp_path / "nowhere.npz")


def test_bad_windows_and_samples(trained):
    rt = trained["rt"]
    with pytest.raises(ValueError, match=r"\(n, 4, 6\)"):
        rt.predict_proba(np.zeros((3, 5, 6)))
    bad = trained["Xt"][:4].copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        rt.predict_proba(bad)
    seq = synthetic_flight(20, 0, 0, seed=5)
    rt.reset()
    for s in seq[:10]:
        rt.update(s)
    with pytest.raises(ValueError, match="6 values"):
        rt.update([0.0] * 5)
    with pytest.raises(ValueError, match="non-finite"):
        rt.update([0.0, np.inf, 0, 0, 0, 0])
    tail = [rt.update(s).cls for s in seq[10:]]  # the rejected samples left no trace
    assert tail == [v.cls for v in rt.scan(seq)[10:]]


# ----------------------------------------------------------------------------- export and sizes
def test_export_layout_summary_and_determinism(trained, tmp_path):
    path, summary, det, rt = trained["path"], trained["summary"], trained["det"], trained["rt"]
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    assert all(a.dtype.kind in "iufU" for a in arrays.values())
    assert set(detector_file.REQUIRED) <= set(arrays)
    assert arrays["lstm_weight_ih"].shape == (64, 6) and arrays["lstm_weight_hh"].shape == (64, 16)
    assert str(arrays["airframe"]) == "typhoon_h480" and int(arrays["n_motors"]) == 6 and int(arrays["P"]) == P
    assert arrays["class_names"].tolist() == ["healthy"] + [f"motor_{i}" for i in range(1, 7)]
    assert int(arrays["alarm_k"]) == 3 and str(arrays["alarm_rule"]) == "consecutive"
    n_nodes = sum(e.tree_.node_count for e in det.forest_.estimators_)
    assert summary["n_tree_nodes"] == rt.n_tree_nodes == n_nodes
    assert rt.tree_max_depth.tolist() == [e.tree_.max_depth for e in det.forest_.estimators_]
    assert summary["bytes"] == path.stat().st_size == rt.file_bytes
    assert summary["n_parameters"] == rt.n_parameters == det.n_parameters()  # export.json and metrics.json agree
    assert det.parameter_counts() == rt.parameter_counts == {k: summary[k] for k in rt.parameter_counts}
    n_lstm = sum(p.numel() for p in det.forecaster.net_.lstm.parameters())
    assert rt.n_lstm_parameters == 4 * 16 * 6 + 4 * 16 * 16 + 8 * 16 == n_lstm
    assert rt.nbytes == sum(a.nbytes for a in arrays.values())
    assert rt.flops_per_window() == 2 * ((P + 1) * 64 * 6 + P * 64 * 16) + int(rt.tree_max_depth.sum())
    assert rt.flops_per_window("mean") < rt.flops_per_window("max")
    # the same model gives the same bytes
    again = export_detector(det, trained["norm"], P, "typhoon_h480", 6, tmp_path / "again.npz", alarm={"k": 3})
    assert (tmp_path / "again.npz").read_bytes() == path.read_bytes() and again["bytes"] == summary["bytes"]


# ------------------------------------------------------------------------- numpy only, on a Pi
def test_runtime_imports_only_numpy_and_the_standard_library():
    """Every module of the package: numpy, the standard library and its own modules, nothing else."""
    modules = sorted(RUNTIME_DIR.glob("*.py"))
    assert {m.stem for m in modules} >= {"detector_file", "lstm", "forest", "context", "alarm", "scan", "profiling",
                                         "detector", "cli", "__init__"}
    for module in modules:
        tree = ast.parse(module.read_text())
        top = {id(n) for n in tree.body}
        names, lazy = set(), set()
        for node in ast.walk(tree):
            found = set()
            if isinstance(node, ast.Import):
                found = {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    assert node.level == 1, f"{module.name}: imports from outside the package"
                else:
                    found = {node.module.split(".")[0]}
            (names if id(node) in top else lazy).update(found)
        assert names - {"numpy"} <= set(sys.stdlib_module_names), (module.name, names)
        assert lazy - {"numpy"} <= set(sys.stdlib_module_names), (module.name, lazy)


BLOCKER = """
import importlib.abc, importlib.util, sys
BLOCKED = {"torch", "sklearn", "scipy", "pandas", "joblib", "pyarrow", "pipeline", "mlflow"}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError("blocked on the Pi: " + name)
        return None
sys.meta_path.insert(0, Block())
for m in [m for m in sys.modules if m.split(".")[0] in BLOCKED]:
    del sys.modules[m]
"""


def test_runtime_runs_where_torch_and_sklearn_cannot_be_imported(trained, tmp_path):
    """The package copied alone (as onto the vehicle) runs with torch, sklearn, pandas and the
    pipeline unimportable: the same probabilities, and its command line prints the latency table."""
    Xt = trained["Xt"][:300]
    np.save(tmp_path / "windows.npy", Xt)
    alone = tmp_path / "vehicle"
    shutil.copytree(RUNTIME_DIR, alone / "hexfdi_runtime", ignore=shutil.ignore_patterns("__pycache__"))
    script = BLOCKER + textwrap.dedent(f"""
        import json
        try:
            import torch
        except ImportError:
            pass
        else:
            raise SystemExit("the blocker did not work")
        before = set(sys.modules)
        sys.path.insert(0, {str(alone)!r})
        import hexfdi_runtime as rt
        assert rt.__file__.startswith({str(alone)!r}), rt.__file__
        import numpy as np
        det = rt.Detector.load({str(trained["path"])!r})
        proba = det.predict_proba(np.load({str(tmp_path / "windows.npy")!r}))
        np.save({str(tmp_path / "proba.npy")!r}, proba)
        v = [det.update(s) for s in np.load({str(tmp_path / "windows.npy")!r})[0]]
        new = {{m.split(".")[0] for m in set(sys.modules) - before}}
        print(json.dumps({{"cls": v[-1].cls, "third_party": sorted(new - set(sys.stdlib_module_names))}}))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(info["third_party"]) <= {"numpy", "hexfdi_runtime"}, info
    np.testing.assert_array_equal(np.load(tmp_path / "proba.npy"), trained["rt"].predict_proba(Xt))
    assert info["cls"] == int(trained["rt"].predict(Xt[:1])[0])
    # its command line (python -m hexfdi_runtime profile): summary and latency table, numpy only
    cli = BLOCKER + f"sys.path.insert(0, {str(alone)!r}); import runpy\n" \
                    f"sys.argv = ['hexfdi-runtime', 'profile', '--model', {str(trained['path'])!r}]\n" \
                    "runpy.run_module('hexfdi_runtime', run_name='__main__')"
    out = subprocess.run([sys.executable, "-c", cli], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "streaming update" in out.stdout and "windows/s" in out.stdout


def test_profile_latency_reports_streaming_and_batch(trained):
    r = runtime.profile_latency(trained["rt"], n_windows=200, batch_size=256, repeats=1)
    s = r["streaming_us"]
    assert s["n"] == 200 and 0 < s["p50"] <= s["p99"] <= s["max"]
    assert r["batch"]["windows_per_s"] > 0
    assert r["flops_per_window"] == trained["rt"].flops_per_window()


def test_new_streams_are_independent_and_start_as_a_fresh_load(tmp_path):
    path = tmp_path / "detector.npz"
    write_npz(path, toy_arrays(alarm_k=3))
    base = Detector.load(path)
    a, b = base.new_stream(), base.new_stream()
    fresh = Detector.load(path)
    for row in [HEALTHY] * 5 + [M3] * 10:
        va, vf = a.update(row), fresh.update(row)
        assert (va.cls, va.probability, va.alarm, va.alarm_step) == (vf.cls, vf.probability, vf.alarm, vf.alarm_step)
    assert a.update(M3).alarm and not b.update(HEALTHY).alarm and b.update(HEALTHY).step == 1
    assert base._step == -1 and a.forest is base.forest
