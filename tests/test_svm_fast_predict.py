"""SvmBaseline's BLAS scoring path (pipeline/models/baselines/svm.py, _rbf_ovr_decision_function) gives
sklearn's SVC.decision_function / predict on many windows, and the libsvm fallback is used where
it should be (few windows, another kernel, two classes, bad input)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.models.baselines import N_CHANNELS, SvmBaseline, flatten_windows
from pipeline.models.baselines import svm as svm_module
from pipeline.models.baselines.svm import _rbf_ovr_decision_function

ATOL = 1e-9  # ovr values are votes (0 .. n_classes - 1) plus a term in (-1/3, 1/3)


def _windows(n: int, labels, seed: int, shift: float = 1.5, L: int = 4):
    """(n, L, 6) windows; class number c > 0 shifts channel (c - 1) % 6, overlapping classes so
    the SVC keeps many support vectors and the decision values are not all clear-cut."""
    rng = np.random.default_rng(seed)
    labels = np.asarray(labels)
    y = labels[rng.integers(0, len(labels), size=n)]
    X = rng.normal(size=(n, L, N_CHANNELS)).astype(np.float32)
    for c in labels:
        if c > 0:
            X[y == c, :, (c - 1) % N_CHANNELS] += shift
    return X, y


def _reference(model: SvmBaseline, X: np.ndarray) -> np.ndarray:
    return model.model_.decision_function(flatten_windows(X))


class _Spy:
    """Counts calls of the wrapped SVC.decision_function (set on the instance)."""

    def __init__(self, svc):
        self.fn, self.calls = svc.decision_function, 0

    def __call__(self, F):
        self.calls += 1
        return self.fn(F)


@pytest.fixture(scope="module")
def seven():
    X, y = _windows(700, np.arange(7), seed=0)
    return SvmBaseline(max_train_samples=None).fit(X, y)


@pytest.fixture(scope="module")
def three():
    X, y = _windows(300, [0, 2, 5], seed=1)  # labels need not be 0..k-1
    return SvmBaseline(max_train_samples=None, gamma=0.05, C=3.0).fit(X, y)


@pytest.mark.parametrize("name", ["seven", "three"])
def test_fast_decision_function_equals_sklearn(name, request):
    model = request.getfixturevalue(name)
    X, _ = _windows(3000, model.classes_, seed=10)
    assert model._use_fast_path(flatten_windows(X))
    ref = _reference(model, X)
    got = model.decision_function(X)
    assert got.shape == ref.shape == (len(X), len(model.classes_))
    np.testing.assert_allclose(got, ref, rtol=0, atol=ATOL)
    # predict = classes_[argmax predict_proba] as before the fast path: same labels
    np.testing.assert_array_equal(model.predict(X), model.classes_[np.argmax(ref, axis=1)])
    np.testing.assert_allclose(model.predict_proba(X), svm_module._softmax(ref), rtol=0, atol=ATOL)


def test_chunk_and_block_boundaries(seven):
    """Tiny kernel chunks and an ovr block size that does not divide n give the same values."""
    X, _ = _windows(2345, seven.classes_, seed=11)
    F = flatten_windows(X)
    ref = seven.model_.decision_function(F)
    got = _rbf_ovr_decision_function(seven.model_, F, chunk_bytes=1, block_rows=100)  # 16-row chunks
    np.testing.assert_allclose(got, ref, rtol=0, atol=ATOL)


def test_fallback_below_threshold_and_for_other_models(seven, monkeypatch):
    threshold = SvmBaseline._fast_min_rows
    spy = _Spy(seven.model_)
    monkeypatch.setattr(seven.model_, "decision_function", spy)
    fast_calls = []
    real_fast = svm_module._rbf_ovr_decision_function
    monkeypatch.setattr(svm_module, "_rbf_ovr_decision_function",
                        lambda *a, **k: fast_calls.append(1) or real_fast(*a, **k))
    X, _ = _windows(threshold, seven.classes_, seed=12)
    seven.decision_function(X[:threshold - 1])
    assert (spy.calls, len(fast_calls)) == (1, 0)
    seven.predict(X)
    assert (spy.calls, len(fast_calls)) == (1, 1)
    bad = X.copy()
    bad[3, 0, 0] = np.nan
    with pytest.raises(ValueError):  # sklearn's own input check, as before
        seven.decision_function(bad)
    assert (spy.calls, len(fast_calls)) == (2, 1)

    Xb, yb = _windows(200, [0, 1], seed=13)  # binary: (n, 2) from the libsvm path
    binary = SvmBaseline(max_train_samples=None).fit(Xb, yb)
    Xt, _ = _windows(threshold + 10, [0, 1], seed=14)
    assert not binary._use_fast_path(flatten_windows(Xt))
    d = binary.decision_function(Xt)
    np.testing.assert_array_equal(d[:, 1], _reference(binary, Xt))
    linear = SvmBaseline(kernel="linear", max_train_samples=None).fit(*_windows(200, np.arange(4), seed=15))
    assert not linear._use_fast_path(flatten_windows(Xt))
    assert len(fast_calls) == 1


@pytest.mark.slow
def test_a_pipeline_trained_model_matches_sklearn(pipeline_repo):
    """The SVM the baselines stage trained and saved (the shared tiny pipeline's), loaded as the
    soak and generalize stages load it."""
    from pipeline.models.baselines import load_saved

    model = load_saved(pipeline_repo.path / "models/baselines/svm.joblib")
    n_features = model.model_.support_vectors_.shape[1]
    assert n_features % N_CHANNELS == 0
    rng = np.random.default_rng(0)
    X = rng.normal(size=(5000, n_features // N_CHANNELS, N_CHANNELS)).astype(np.float32)
    assert model._use_fast_path(flatten_windows(X))
    ref = _reference(model, X)
    np.testing.assert_allclose(model.decision_function(X), ref, rtol=0, atol=ATOL)
    np.testing.assert_array_equal(model.predict(X), model.classes_[np.argmax(ref, axis=1)])
