"""The thesis's baselines (REFERENCE.md section 1) and one physics baseline, all on the same windows.

Every model is a scikit-learn estimator (``BaseEstimator``: params in ``__init__``, ``get_params``
/ ``set_params`` / ``clone`` work): ``fit(X, y, sample_weight=None)`` returns self, ``predict(X)``
-> (n,), ``predict_proba(X)`` -> (n, n_classes) with columns in ``self.classes_`` order, and
``n_parameters()`` for cost reports (what it counts is said per model; None when unfitted).

X is (n, L, 6) float32 windows (L = P + 1) of [roll_rate, pitch_rate, yaw_rate, roll_rate_sp,
pitch_rate_sp, yaw_rate_sp], normalised per channel with the training flights' mean/std;
y (n,) classes 0 (healthy) .. N (motor i failed); sample_weight (n,) the class weights
w_c = n / n_c, or None.

=====================  ===========================================================================
name                   model
=====================  ===========================================================================
logistic_regression    sklearn LogisticRegression (lbfgs, multinomial) on the flattened window
svm                    RBF SVC on the flattened window; on more than ``max_train_samples`` windows
                       it is fitted on a seeded stratified subsample (``fit_note_`` says so);
                       probabilities are the softmax of the one-vs-rest decision function (one
                       fit, consistent with ``predict``; not Platt-calibrated)
random_forest          sklearn RandomForestClassifier on the flattened window, class weights via
                       sample_weight
rotation_forest        two aeon RotationForestClassifiers: stage 1 fault vs no fault, stage 2 which
                       motor (faulty windows only); P = [P(h), P(f) P(motor | f)]
mlp                    torch: Linear 256-128-128-64, each + BatchNorm1d + ReLU, then Linear to the
                       classes; weighted cross-entropy, Adam
lstm_classifier        the pre-trained LstmForecaster frozen, a linear + softmax head on h_{P+1}
rate_residual          physics, no learning beyond thresholds: rate tracking error vs per-motor
                       torque signatures from the airframe geometry
=====================  ===========================================================================

Build one from its params.yaml entry with :func:`make_baseline`; :data:`BASELINES` maps names to
classes.
"""

from __future__ import annotations

import contextlib
import inspect
import math
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.linear_model import LogisticRegression
from sklearn.svm import SVC
from sklearn.tree import DecisionTreeClassifier
from sklearn.utils.validation import check_is_fitted
from torch import nn

try:  # the ovo -> ovr transform SVC.decision_function itself applies (private, so guarded)
    from sklearn.utils.multiclass import _ovr_decision_function
except ImportError:  # pragma: no cover - then SvmBaseline always uses SVC.decision_function
    _ovr_decision_function = None
try:  # a dependency of scikit-learn
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None

from pipeline.common.errors import ParamError
from pipeline.models.hybrid import make_forest, tree_nodes

N_CHANNELS = 6


# --------------------------------------------------------------------------- helpers
def as_windows(X: np.ndarray) -> np.ndarray:
    """X as a float32 (n, L, d) array; ValueError for another shape."""
    X = np.asarray(X, dtype=np.float32)
    if X.ndim != 3:
        raise ValueError(f"X must be windows of shape (n, L, d), got shape {X.shape}")
    return X


def flatten_windows(X: np.ndarray) -> np.ndarray:
    """(n, L, d) windows -> (n, L * d) float32, step-major (step 0's six channels first)."""
    X = as_windows(X)
    return np.ascontiguousarray(X.reshape(len(X), -1))


def _check_y(X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    y = np.asarray(y)
    if y.shape != (len(X),):
        raise ValueError(f"y must have shape ({len(X)},), got {y.shape}")
    if sample_weight is not None:
        sample_weight = np.asarray(sample_weight, dtype=np.float64)
        if sample_weight.shape != (len(X),):
            raise ValueError(f"sample_weight must have shape ({len(X)},), got {sample_weight.shape}")
        if not (np.all(np.isfinite(sample_weight)) and np.all(sample_weight >= 0) and sample_weight.sum() > 0):
            raise ValueError("sample_weight must be finite, >= 0 and not all 0")
    return y, sample_weight


def _softmax(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _positive(prefix: str, name: str, value: Any, integer: bool = False, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok and integer:
        ok = float(value) == int(value)
    if not ok or not value > 0 or not math.isfinite(float(value)):
        kind = "an integer" if integer else "a number"
        raise ParamError(f"{prefix}.{name}", f"must be {kind} > 0, got {value!r}")


class _Baseline(ClassifierMixin, BaseEstimator):
    """Shared behaviour: predict = classes_[argmax predict_proba]; parameter checks."""

    name = ""  # registry name; ParamError paths are ``baselines.<name>.<param>``

    def _prefix(self) -> str:
        return f"baselines.{self.name}"

    def check_params(self) -> None:
        """Raise ParamError naming ``baselines.<name>.<param>`` for an invalid setting."""

    def predict(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self)
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def _fit_flat(self, model, X, y, sample_weight):
        """Fit an sklearn ``model`` on the flattened windows; it becomes ``model_``."""
        F = flatten_windows(X)
        y, sample_weight = _check_y(F, y, sample_weight)
        model.fit(F, y, sample_weight=sample_weight)
        self.model_ = model
        self.classes_ = model.classes_
        return self

    def _proba_flat(self, X):
        check_is_fitted(self)
        return self.model_.predict_proba(flatten_windows(X))

    def n_parameters(self) -> int | None:  # pragma: no cover - overridden
        return None


# --------------------------------------------------------------------------- logistic regression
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


# --------------------------------------------------------------------------- SVM
def stratified_subsample(y: np.ndarray, size: int, seed: int) -> np.ndarray:
    """Sorted indices of a seeded stratified subsample of ``size`` of ``len(y)`` items: each class
    keeps its share (largest remainders), at least one window of every class."""
    y = np.asarray(y)
    n = len(y)
    if size >= n:
        return np.arange(n)
    classes, counts = np.unique(y, return_counts=True)
    exact = counts * (size / n)
    take = np.maximum(np.floor(exact).astype(int), 1)
    take = np.minimum(take, counts)
    short = size - take.sum()
    if short > 0:
        for c in np.argsort(-(exact - np.floor(exact)), kind="stable"):
            if short == 0:
                break
            if take[c] < counts[c]:
                take[c] += 1
                short -= 1
    rng = np.random.default_rng(seed)
    picks = [rng.choice(np.flatnonzero(y == c), size=k, replace=False) for c, k in zip(classes, take)]
    return np.sort(np.concatenate(picks))


def _ovo_pair_coefs(svc: SVC) -> np.ndarray:
    """(n_SV, n_pairs) weights W with ovo decision values = K(X, SVs) @ W + intercept, in
    libsvm's pair order (i, j), i < j. libsvm keeps the SVs grouped by class in class order
    (``n_support_``); for pair (i, j) the class-i SVs weigh with ``dual_coef_[j - 1]`` and the
    class-j SVs with ``dual_coef_[i]`` (svm_predict_values), the rest 0. The value is positive
    for class i; the intercept is -rho (multiclass: ``intercept_`` as stored)."""
    coef = np.asarray(svc._dual_coef_, dtype=np.float64)
    n_sv = np.asarray(svc._n_support, dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(n_sv)])
    k = len(n_sv)
    W = np.zeros((coef.shape[1], k * (k - 1) // 2))
    p = 0
    for i in range(k):
        si = slice(start[i], start[i + 1])
        for j in range(i + 1, k):
            sj = slice(start[j], start[j + 1])
            W[si, p] = coef[j - 1, si]
            W[sj, p] = coef[i, sj]
            p += 1
    return W


def _rbf_ovr_decision_function(svc: SVC, F: np.ndarray, chunk_bytes: int, block_rows: int = 16384) -> np.ndarray:
    """``svc.decision_function(F)`` for a fitted multiclass RBF SVC with decision_function_shape
    "ovr", with BLAS instead of libsvm's one-row-at-a-time loop; equal to it up to rounding
    (~1e-12; the kernel uses |x|^2 - 2 x.sv + |sv|^2 instead of sum (x - sv)^2).

    Per chunk of rows (K = chunk x n_SV float64 of about ``chunk_bytes``, cache-sized):
    -gamma * |x - sv|^2 as one GEMM of [x, |x|^2, 1] with [2 gamma sv, -gamma, -gamma |sv|^2],
    clipped at 0 (rounding), exp in place, then the ovo values K @ W + intercept; every
    ``block_rows`` rows sklearn's own ``_ovr_decision_function(dec < 0, -dec, n_classes)``.
    BLAS runs single-threaded here: these narrow GEMMs are faster so (and much faster on a busy
    machine) than with OpenBLAS's threads."""
    sv = np.asarray(svc.support_vectors_, dtype=np.float64)
    n_sv, d = sv.shape
    gamma = float(svc._gamma)
    n_classes = len(svc.classes_)
    W = _ovo_pair_coefs(svc)
    intercept = np.asarray(svc._intercept_, dtype=np.float64)
    B = np.empty((d + 2, n_sv))
    B[:d] = (2.0 * gamma) * sv.T
    B[d] = -gamma
    B[d + 1] = -gamma * np.einsum("ij,ij->i", sv, sv)
    rows = int(min(max(chunk_bytes // (8 * max(n_sv, 1)), 16), 8192))
    block_rows = max(int(block_rows) // rows, 1) * rows
    n = len(F)
    out = np.empty((n, n_classes))
    A = np.empty((rows, d + 2))
    K = np.empty((rows, n_sv))
    dec = np.empty((min(block_rows, n), W.shape[1]))
    limit = threadpool_limits(limits=1, user_api="blas") if threadpool_limits else contextlib.nullcontext()
    with limit:
        for b0 in range(0, n, block_rows):
            b1 = min(b0 + block_rows, n)
            for c0 in range(b0, b1, rows):
                c1 = min(c0 + rows, b1)
                m = c1 - c0
                a, k = A[:m], K[:m]
                a[:, :d] = F[c0:c1]  # float32 -> float64, as SVC.decision_function converts
                np.einsum("ij,ij->i", a[:, :d], a[:, :d], out=a[:, d])
                a[:, d + 1] = 1.0
                np.matmul(a, B, out=k)
                np.minimum(k, 0.0, out=k)
                np.exp(k, out=k)
                np.matmul(k, W, out=dec[c0 - b0:c1 - b0])
            blk = dec[:b1 - b0]
            blk += intercept
            out[b0:b1] = _ovr_decision_function(blk < 0, -blk, n_classes)
    return out


class SvmBaseline(_Baseline):
    """Kernel SVC (RBF by default) on the flattened window.

    An RBF SVC costs O(n^2) or worse to fit, so on more than ``max_train_samples`` windows it is
    fitted on a seeded stratified subsample of that size (``fit_note_`` records it, e.g.
    "RBF SVC fitted on 5000 of 30000 windows (stratified subsample)"); ``max_train_samples``
    None fits on all. sample_weight (of the kept windows) goes to SVC.fit.

    Probabilities: the softmax of the one-vs-rest ``decision_function`` (vote counts plus a
    bounded confidence). One fit, argmax equal to the SVC's own vote, cheap; not calibrated.
    SVC(probability=True) was not used: it runs an internal 5-fold CV (about 5x the fit time) and
    its probabilities can disagree with ``predict``.

    Scoring: ``decision_function`` (so ``predict_proba`` and ``predict``) on ``_fast_min_rows``
    windows or more of a multiclass RBF model computes the kernel with BLAS in chunks
    (:func:`_rbf_ovr_decision_function`, about 10x faster than libsvm's per-window loop, same
    values up to ~1e-12); fewer windows, another kernel, two classes or non-finite input go to
    ``SVC.decision_function`` as before.

    n_parameters(): support vectors x features + dual coefficients + intercepts.
    """

    name = "svm"
    _fast_min_rows = 2000  # below: SVC.decision_function (libsvm); at or above: the BLAS path
    _fast_chunk_bytes = 8 << 20  # kernel chunk size (rows x n_SV float64); cache-sized is fastest

    def __init__(self, C: float = 1.0, kernel: str = "rbf", gamma: str | float = "scale",
                 max_train_samples: int | None = 5000, cache_size_mb: float = 500.0, seed: int = 0):
        self.C = C
        self.kernel = kernel
        self.gamma = gamma
        self.max_train_samples = max_train_samples
        self.cache_size_mb = cache_size_mb
        self.seed = seed

    def check_params(self) -> None:
        p = self._prefix()
        _positive(p, "C", self.C)
        _positive(p, "max_train_samples", self.max_train_samples, integer=True, allow_none=True)
        _positive(p, "cache_size_mb", self.cache_size_mb)
        if self.kernel not in ("rbf", "linear", "poly", "sigmoid"):
            raise ParamError(f"{p}.kernel", f"must be rbf, linear, poly or sigmoid, got {self.kernel!r}")
        if not (self.gamma in ("scale", "auto") or (isinstance(self.gamma, (int, float)) and self.gamma > 0)):
            raise ParamError(f"{p}.gamma", f"must be 'scale', 'auto' or a number > 0, got {self.gamma!r}")

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        F = flatten_windows(X)
        y, sample_weight = _check_y(F, y, sample_weight)
        n = len(F)
        if self.max_train_samples is not None and n > int(self.max_train_samples):
            idx = stratified_subsample(y, int(self.max_train_samples), int(self.seed))
            self.fit_note_ = f"{self.kernel.upper()} SVC fitted on {len(idx)} of {n} windows (stratified subsample)"
        else:
            idx = np.arange(n)
            self.fit_note_ = f"{self.kernel.upper()} SVC fitted on all {n} windows"
        self.n_fit_samples_ = int(len(idx))
        self.model_ = SVC(C=float(self.C), kernel=self.kernel, gamma=self.gamma, cache_size=float(self.cache_size_mb),
                          decision_function_shape="ovr", random_state=int(self.seed))
        self.model_.fit(F[idx], y[idx], sample_weight=None if sample_weight is None else sample_weight[idx])
        self.classes_ = self.model_.classes_
        return self

    def _use_fast_path(self, F: np.ndarray) -> bool:
        m = self.model_
        return (_ovr_decision_function is not None and len(F) >= self._fast_min_rows and m.kernel == "rbf"
                and m.decision_function_shape == "ovr" and len(m.classes_) > 2 and not m._sparse
                and F.shape[1] == m.support_vectors_.shape[1] and bool(np.isfinite(F).all()))

    def decision_function(self, X):
        check_is_fitted(self)
        F = flatten_windows(X)
        if self._use_fast_path(F):
            return _rbf_ovr_decision_function(self.model_, F, int(self._fast_chunk_bytes))
        d = self.model_.decision_function(F)
        if d.ndim == 1:  # two classes: positive means classes_[1]
            d = np.stack([np.zeros_like(d), d], axis=1)
        return d

    def predict_proba(self, X):
        return _softmax(self.decision_function(X))

    def n_parameters(self):
        m = getattr(self, "model_", None)
        if m is None:
            return None
        return int(m.support_vectors_.size + m.dual_coef_.size + m.intercept_.size)


# --------------------------------------------------------------------------- random forest
class RandomForestBaseline(_Baseline):
    """Random forest (Gini) on the raw flattened window; class weights come in as sample_weight.

    n_parameters(): total tree nodes.
    """

    name = "random_forest"

    def __init__(self, n_estimators: int = 20, max_depth: int | None = None, min_samples_leaf: int = 1,
                 max_features: str | float | int = "sqrt", criterion: str = "gini", seed: int = 0, n_jobs: int = 1):
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.criterion = criterion
        self.seed = seed
        self.n_jobs = n_jobs

    def check_params(self) -> None:
        p = self._prefix()
        _positive(p, "n_estimators", self.n_estimators, integer=True)
        _positive(p, "max_depth", self.max_depth, integer=True, allow_none=True)
        _positive(p, "min_samples_leaf", self.min_samples_leaf, integer=True)
        if self.criterion not in ("gini", "entropy", "log_loss"):
            raise ParamError(f"{p}.criterion", f"must be gini, entropy or log_loss, got {self.criterion!r}")

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        model = make_forest(self.n_estimators, self.max_depth, self.min_samples_leaf, self.max_features,
                            self.criterion, self.seed, self.n_jobs)
        return self._fit_flat(model, X, y, sample_weight)

    def predict_proba(self, X):
        return self._proba_flat(X)

    def n_parameters(self):
        m = getattr(self, "model_", None)
        return None if m is None else tree_nodes(m.estimators_)


# --------------------------------------------------------------------------- rotation forest
def _mean_weight_per_label(labels: np.ndarray, sample_weight: np.ndarray | None) -> dict | None:
    """{label: mean sample_weight of its windows}, or None without weights."""
    if sample_weight is None:
        return None
    return {lab.item(): float(sample_weight[labels == lab].mean()) for lab in np.unique(labels)}


def _rotation_proba(stage, F: np.ndarray, chunk: int = 32768) -> np.ndarray:
    """``stage.predict_proba(F)`` of a fitted aeon ``RotationForestClassifier``, the same numbers
    computed cache-sized: aeon rotates all windows for one tree at a time, group by group
    (``(F[:, g] - mean_) @ components_.T``, each step over the whole array, most of its predict
    time on long inputs); here the windows go through every tree in chunks of ``chunk``, with the
    same operations on the same operands, cast to float32 as aeon does
    (tests/test_baselines.py compares both). F (n, n_features) -> (n, n_classes)."""
    if stage.n_classes_ == 1:
        return np.repeat([[1.0]], len(F), axis=0)
    X = stage._prepare_predict_X(F)
    rotations = [[(np.asarray(g), p.mean_, p.components_.T) for p, g in zip(pcas, groups)]
                 for pcas, groups in zip(stage._pcas, stage._groups)]
    widths = [sum(ct.shape[1] for *_, ct in rot) for rot in rotations]
    probas = []
    for a in range(0, len(X), chunk):
        Xc = X[a:a + chunk]
        per_tree = []
        for rot, width, tree in zip(rotations, widths, stage.estimators_):
            Xt = np.empty((len(Xc), width), np.float32)
            pos = 0
            for g, mean, ct in rot:
                Xt[:, pos:pos + ct.shape[1]] = (Xc[:, g] - mean) @ ct
                pos += ct.shape[1]
            if not np.isfinite(Xt).all():
                np.nan_to_num(Xt, False, 0, np.finfo(np.float32).max, np.finfo(np.float32).min)
            p = tree.predict_proba(Xt, check_input=False)
            if p.shape[1] != stage.n_classes_:
                full = np.zeros((len(Xc), stage.n_classes_))
                full[:, [stage._class_dictionary[k] for k in tree.classes_]] = p
                p = full
            per_tree.append(p)
        probas.append(np.sum(per_tree, axis=0))          # aeon's sum over the trees
    out = np.concatenate(probas)
    return out / (np.ones(stage.n_classes_) * stage._n_estimators)


class RotationForestBaseline(_Baseline):
    """Two-stage rotation forest (the thesis's): stage 1 fault vs no fault on all windows, stage 2
    which motor on the faulty windows only, both aeon ``RotationForestClassifier``
    (``aeon.classification.sklearn``) on the flattened window.

    P(healthy) = stage 1's P(no fault); P(motor i) = P(fault) * stage 2's P(motor i | fault);
    predict is the argmax of that.

    Weights: aeon's ``fit(X, y)`` takes no sample_weight. Instead of resampling, each stage's
    trees get ``class_weight`` = the mean sample_weight of each of that stage's labels (the
    trees are sklearn DecisionTreeClassifiers with entropy, aeon's default, plus that
    class_weight). This is exact when sample_weight depends only on the class, as the pipeline's
    w_c = n / n_c does; per-window weights within a class are averaged. Without sample_weight
    the stages are unweighted.

    n_estimators: rotation trees per stage (aeon's default is 200; 20 here, as the forest).
    min_group / max_group: features per PCA group; remove_proportion: share of cases dropped
    before each group's PCA. max_features: features tried per split by each tree (None = all,
    the classic rotation forest; "sqrt" is about 5x faster). max_train_samples: None fits on all
    windows, a number fits on a seeded stratified subsample of that size (``fit_note_`` says
    which).

    Cost: the trees dominate (an entropy tree over all 24 features of 30k windows takes seconds),
    so the defaults take minutes on 30k windows on one core; see max_features /
    max_train_samples / n_jobs.
    n_parameters(): tree nodes + PCA rotation coefficients of both stages.
    """

    name = "rotation_forest"

    def __init__(self, n_estimators: int = 20, min_group: int = 3, max_group: int = 3,
                 remove_proportion: float = 0.5, max_features: str | float | int | None = None,
                 max_train_samples: int | None = None, seed: int = 0, n_jobs: int = 1):
        self.n_estimators = n_estimators
        self.min_group = min_group
        self.max_group = max_group
        self.remove_proportion = remove_proportion
        self.max_features = max_features
        self.max_train_samples = max_train_samples
        self.seed = seed
        self.n_jobs = n_jobs

    def check_params(self) -> None:
        p = self._prefix()
        _positive(p, "n_estimators", self.n_estimators, integer=True)
        _positive(p, "min_group", self.min_group, integer=True)
        _positive(p, "max_group", self.max_group, integer=True)
        if self.max_group < self.min_group:
            raise ParamError(f"{p}.max_group", f"must be >= min_group ({self.min_group}), got {self.max_group}")
        if not (isinstance(self.remove_proportion, (int, float)) and 0 < self.remove_proportion <= 1):
            raise ParamError(f"{p}.remove_proportion", f"must be in (0, 1], got {self.remove_proportion!r}")
        _positive(p, "max_train_samples", self.max_train_samples, integer=True, allow_none=True)
        mf = self.max_features
        if not (mf is None or mf in ("sqrt", "log2") or (isinstance(mf, (int, float)) and not isinstance(mf, bool)
                                                          and mf > 0)):
            raise ParamError(f"{p}.max_features", f"must be null, 'sqrt', 'log2' or a number > 0, got {mf!r}")

    def _stage(self, labels: np.ndarray, sample_weight: np.ndarray | None, seed: int):
        from aeon.classification.sklearn import RotationForestClassifier  # aeon's import takes ~3 s

        tree = DecisionTreeClassifier(criterion="entropy", max_features=self.max_features,
                                      class_weight=_mean_weight_per_label(labels, sample_weight))
        return RotationForestClassifier(n_estimators=int(self.n_estimators), min_group=int(self.min_group),
                                        max_group=int(self.max_group), remove_proportion=float(self.remove_proportion),
                                        base_estimator=tree, n_jobs=int(self.n_jobs), random_state=seed)

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        F = flatten_windows(X)
        y, sample_weight = _check_y(F, y, sample_weight)
        self.classes_ = np.unique(y)
        if self.classes_[0] != 0 or len(self.classes_) < 2:
            raise ValueError(f"rotation_forest needs healthy (0) and faulty windows, got classes {self.classes_.tolist()}")
        n = len(F)
        if self.max_train_samples is not None and n > int(self.max_train_samples):
            idx = stratified_subsample(y, int(self.max_train_samples), int(self.seed))
            F, y = F[idx], y[idx]
            sample_weight = None if sample_weight is None else sample_weight[idx]
            self.fit_note_ = f"rotation forest fitted on {len(idx)} of {n} windows (stratified subsample)"
        else:
            self.fit_note_ = f"rotation forest fitted on all {n} windows"
        fault = (y != 0).astype(np.int64)
        self.detector_ = self._stage(fault, sample_weight, int(self.seed)).fit(F, fault)
        faulty = np.flatnonzero(fault)
        self.motor_classes_ = self.classes_[1:]
        if len(self.motor_classes_) > 1:
            w = None if sample_weight is None else sample_weight[faulty]
            self.isolator_ = self._stage(y[faulty], w, int(self.seed) + 1).fit(F[faulty], y[faulty])
        else:
            self.isolator_ = None  # one faulty class: P(motor | fault) = 1
        return self

    def predict_proba(self, X):
        check_is_fitted(self)
        F = flatten_windows(X)
        p1 = _rotation_proba(self.detector_, F)  # columns [no fault, fault]
        out = np.empty((len(F), len(self.classes_)))
        out[:, 0] = p1[:, 0]
        if self.isolator_ is None:
            out[:, 1] = p1[:, 1]
        else:
            p2 = _rotation_proba(self.isolator_, F)
            assert np.array_equal(self.isolator_.classes_, self.motor_classes_)
            out[:, 1:] = p1[:, 1:2] * p2
        return out

    def n_parameters(self):
        if getattr(self, "detector_", None) is None:
            return None
        total = 0
        for stage in (self.detector_, self.isolator_):
            if stage is None:
                continue
            total += tree_nodes(stage.estimators_)
            total += int(sum(p.components_.size for pcas in stage._pcas for p in pcas))
        return total


# --------------------------------------------------------------------------- torch helpers
def _class_index(classes: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.searchsorted(classes, y).astype(np.int64)


def _train_torch(net: nn.Module, F: np.ndarray, yi: np.ndarray, sample_weight: np.ndarray | None, *, lr: float,
                 batch_size: int, epochs: int, seed: int, weight_decay: float = 0.0) -> list[dict]:
    """Adam on cross-entropy weighted by sample_weight (normalised to mean 1 over the training
    set, so the weights change the balance, not the step size). Shuffles with a seeded numpy rng;
    batches of one window are skipped (BatchNorm needs two). Returns the per-epoch losses."""
    n = len(F)
    w = np.ones(n, dtype=np.float32) if sample_weight is None else (sample_weight / sample_weight.mean()).astype(np.float32)
    Ft, yt, wt = torch.from_numpy(F), torch.from_numpy(yi), torch.from_numpy(w)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    loss_fn = nn.CrossEntropyLoss(reduction="none")
    rng = np.random.default_rng(seed)
    history = []
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(n)
        total, count = 0.0, 0
        for i in range(0, n, batch_size):
            idx = torch.from_numpy(order[i:i + batch_size])
            if len(idx) < 2:
                continue
            loss = (loss_fn(net(Ft[idx]), yt[idx]) * wt[idx]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        history.append({"epoch": epoch + 1, "train_loss": total / max(count, 1)})
    net.eval()
    return history


def _torch_proba(net: nn.Module, F: np.ndarray, n_classes: int, chunk: int = 8192) -> np.ndarray:
    out = [np.zeros((0, n_classes))]
    with torch.no_grad():
        for i in range(0, len(F), chunk):
            out.append(torch.softmax(net(torch.from_numpy(F[i:i + chunk])), dim=1).double().numpy())
    return np.concatenate(out)


def _check_torch(prefix: str, est) -> None:
    _positive(prefix, "lr", est.lr)
    _positive(prefix, "batch_size", est.batch_size, integer=True)
    _positive(prefix, "epochs", est.epochs, integer=True)
    _positive(prefix, "threads", est.threads, integer=True)


class MlpNet(nn.Module):
    """Flattened window -> [Linear + BatchNorm1d + ReLU] per hidden width -> Linear to classes."""

    def __init__(self, n_inputs: int, hidden: Sequence[int], n_classes: int):
        super().__init__()
        layers: list[nn.Module] = []
        width = n_inputs
        for h in hidden:
            layers += [nn.Linear(width, int(h)), nn.BatchNorm1d(int(h)), nn.ReLU()]
            width = int(h)
        layers.append(nn.Linear(width, n_classes))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


# --------------------------------------------------------------------------- MLP
class MlpBaseline(_Baseline):
    """The thesis's MLP: Linear 256-128-128-64, each followed by BatchNorm1d and ReLU, then a
    Linear to the classes, on the flattened window. Cross-entropy weighted by sample_weight, Adam.

    hidden: widths. lr, batch_size, epochs, weight_decay: training. seed: torch.manual_seed and
    the shuffling rng. threads: torch.set_num_threads (set in fit; same seed and threads give
    the same model). n_parameters(): trainable weights (BatchNorm's affine included).
    """

    name = "mlp"

    def __init__(self, hidden: Sequence[int] = (256, 128, 128, 64), lr: float = 1e-3, batch_size: int = 256,
                 epochs: int = 20, weight_decay: float = 0.0, seed: int = 0, threads: int = 1):
        self.hidden = hidden
        self.lr = lr
        self.batch_size = batch_size
        self.epochs = epochs
        self.weight_decay = weight_decay
        self.seed = seed
        self.threads = threads

    def check_params(self) -> None:
        p = self._prefix()
        _check_torch(p, self)
        h = self.hidden
        if isinstance(h, (str, bytes)) or not hasattr(h, "__len__") or len(h) == 0:
            raise ParamError(f"{p}.hidden", f"must be a non-empty list of layer widths, got {h!r}")
        for v in h:
            _positive(p, "hidden", v, integer=True)
        if not (isinstance(self.weight_decay, (int, float)) and self.weight_decay >= 0):
            raise ParamError(f"{p}.weight_decay", f"must be a number >= 0, got {self.weight_decay!r}")

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        F = flatten_windows(X)
        y, sample_weight = _check_y(F, y, sample_weight)
        torch.set_num_threads(int(self.threads))
        torch.manual_seed(int(self.seed))
        self.classes_ = np.unique(y)
        self.net_ = MlpNet(F.shape[1], [int(h) for h in self.hidden], len(self.classes_))
        self.history_ = _train_torch(self.net_, F, _class_index(self.classes_, y), sample_weight, lr=float(self.lr),
                                     batch_size=int(self.batch_size), epochs=int(self.epochs), seed=int(self.seed),
                                     weight_decay=float(self.weight_decay))
        return self

    def predict_proba(self, X):
        check_is_fitted(self)
        return _torch_proba(self.net_, flatten_windows(X), len(self.classes_))

    def n_parameters(self):
        net = getattr(self, "net_", None)
        return None if net is None else int(sum(p.numel() for p in net.parameters()))


# --------------------------------------------------------------------------- LSTM classifier
class LstmClassifierBaseline(_Baseline):
    """The thesis's LSTM classifier: the pre-trained :class:`~pipeline.models.lstm.LstmForecaster`
    frozen (never refitted), a linear + softmax head on its final hidden state h_{P+1}
    (``forecaster.encode``), trained with (sample-weighted) cross-entropy and Adam.

    Since the LSTM is frozen, h_{P+1} is computed once per fit and the head trained on it, which
    is the same model as back-propagating through a frozen LSTM, only faster.

    lr, batch_size, epochs, weight_decay, seed, threads: as :class:`MlpBaseline`.
    n_parameters(): the head plus the forecaster (what inference runs);
    n_head_parameters(): the head alone (what fit trains). ``clone`` shares the forecaster.
    """

    name = "lstm_classifier"

    def __init__(self, forecaster=None, lr: float = 5e-3, batch_size: int = 256, epochs: int = 30,
                 weight_decay: float = 0.0, seed: int = 0, threads: int = 1):
        self.forecaster = forecaster
        self.lr = lr
        self.batch_size = batch_size
        self.epochs = epochs
        self.weight_decay = weight_decay
        self.seed = seed
        self.threads = threads

    def __sklearn_clone__(self):
        params = self.get_params(deep=False)
        fc = params.pop("forecaster")
        return type(self)(forecaster=fc, **{k: clone(v, safe=False) for k, v in params.items()})

    def check_params(self) -> None:
        p = self._prefix()
        _check_torch(p, self)
        if self.forecaster is None or not hasattr(self.forecaster, "encode"):
            raise ParamError(f"{p}.forecaster", "needs a fitted LstmForecaster (the pretrain stage's output)")
        if not (isinstance(self.weight_decay, (int, float)) and self.weight_decay >= 0):
            raise ParamError(f"{p}.weight_decay", f"must be a number >= 0, got {self.weight_decay!r}")

    def features(self, X) -> np.ndarray:
        return np.ascontiguousarray(self.forecaster.encode(as_windows(X)), dtype=np.float32)

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        X = as_windows(X)
        y, sample_weight = _check_y(X, y, sample_weight)
        H = self.features(X)
        torch.set_num_threads(int(self.threads))
        torch.manual_seed(int(self.seed))
        self.classes_ = np.unique(y)
        self.head_ = nn.Linear(H.shape[1], len(self.classes_))
        self.history_ = _train_torch(self.head_, H, _class_index(self.classes_, y), sample_weight, lr=float(self.lr),
                                     batch_size=int(self.batch_size), epochs=int(self.epochs), seed=int(self.seed),
                                     weight_decay=float(self.weight_decay))
        return self

    def predict_proba(self, X):
        check_is_fitted(self)
        return _torch_proba(self.head_, self.features(X), len(self.classes_))

    def n_head_parameters(self):
        head = getattr(self, "head_", None)
        return None if head is None else int(sum(p.numel() for p in head.parameters()))

    def n_parameters(self):
        head = self.n_head_parameters()
        if head is None:
            return None
        try:
            return head + int(self.forecaster.n_parameters())
        except Exception:  # a forecaster without n_parameters
            return head


# --------------------------------------------------------------------------- physics baseline
def motor_signatures(rotor_xy_m, spin, k_moment: float, inertia_kgm2) -> np.ndarray:
    """(N, 3) unit vectors: direction of the change in body angular acceleration (FRD) when
    motor i loses thrust dT > 0. Thrust acts along -z at (x_i, y_i); the torque change is
    (+y_i, -x_i, +spin_i * k_moment) * dT (spin +1 = CW seen from above), divided by the
    principal inertia. For the hexa-x this is REFERENCE.md Table 1.2."""
    xy = np.asarray(rotor_xy_m, dtype=np.float64).reshape(-1, 2)
    s = np.asarray(spin, dtype=np.float64).reshape(-1)
    J = np.asarray(inertia_kgm2, dtype=np.float64).reshape(3)
    sig = np.stack([xy[:, 1], -xy[:, 0], s * float(k_moment)], axis=1) / J[None, :]
    return sig / np.linalg.norm(sig, axis=1, keepdims=True)


class RateResidualBaseline(_Baseline):
    """Physics baseline (none of the thesis's models): rate tracking residuals matched to each
    motor's torque signature. It needs no training beyond its thresholds.

    1. De-normalise the window with ``mean``/``std`` (6,) and take the rate tracking error
       e = rate - setpoint (rad/s), (L, 3) per window.
    2. Detect: a fault is flagged when, on any axis a, |e_a| at the window's last step exceeds
       ``threshold_scale`` x thr_a, where thr_a is the ``threshold_quantile`` quantile of |e_a|
       over the healthy (y == 0) training windows (fit sets only these three numbers).
    3. Isolate: the motor whose signature (:func:`motor_signatures`: torque change
       (+y_i, -x_i, +s_i k_moment) / inertia) has the largest cosine similarity with the
       error vector ``score_on``: "latest" (e at the last step, the default: the error a stop
       leaves builds up in the signature direction and stays there while the controller
       saturates) or "change" (e_last - e_first over the window; removes a steady tracking bias
       but fades once the error saturates).

    Geometry comes in as plain lists so get_params/clone work: ``rotor_xy_m`` (N, 2) m,
    ``spin`` (N,) +1 CW, ``k_moment`` (rotor yaw moment per N of thrust), ``inertia_kgm2`` (3,).
    :meth:`from_airframe` fills them from an :class:`~pipeline.sim.airframes.Airframe`.

    classes_ is always 0..N (it can name any motor, seen in training or not). predict_proba is
    one-hot of the decision (a hard rule, so log-loss style metrics are not meaningful for it);
    :meth:`scores` gives the soft quantities (exceedance ratio and cosine per motor).
    sample_weight is accepted and ignored. n_parameters(): 3 (the fitted per-axis thresholds).
    """

    name = "rate_residual"

    def __init__(self, mean: Sequence[float] | None = None, std: Sequence[float] | None = None,
                 rotor_xy_m: Sequence[Sequence[float]] | None = None, spin: Sequence[float] | None = None,
                 k_moment: float = 0.06, inertia_kgm2: Sequence[float] | None = None,
                 threshold_quantile: float = 0.999, threshold_scale: float = 1.5, score_on: str = "latest",
                 inputs: str = "rates_and_setpoints"):
        self.mean = mean
        self.std = std
        self.inputs = inputs
        self.rotor_xy_m = rotor_xy_m
        self.spin = spin
        self.k_moment = k_moment
        self.inertia_kgm2 = inertia_kgm2
        self.threshold_quantile = threshold_quantile
        self.threshold_scale = threshold_scale
        self.score_on = score_on

    @classmethod
    def from_airframe(cls, airframe, mean: Sequence[float], std: Sequence[float], **kwargs) -> "RateResidualBaseline":
        return cls(mean=[float(v) for v in mean], std=[float(v) for v in std],
                   rotor_xy_m=np.asarray(airframe.rotor_xy_m, dtype=float).tolist(),
                   spin=np.asarray(airframe.spin, dtype=float).tolist(), k_moment=float(airframe.k_moment),
                   inertia_kgm2=np.asarray(airframe.inertia_kgm2, dtype=float).tolist(), **kwargs)

    def check_params(self) -> None:
        p = self._prefix()
        for key in ("mean", "std"):
            v = getattr(self, key)
            if v is None or np.asarray(v, dtype=float).shape != (N_CHANNELS,):
                raise ParamError(f"{p}.{key}", f"needs the {N_CHANNELS} per-channel normalisation values, got {v!r}")
        if not np.all(np.asarray(self.std, dtype=float) > 0):
            raise ParamError(f"{p}.std", f"must be > 0, got {self.std!r}")
        xy = np.asarray(self.rotor_xy_m if self.rotor_xy_m is not None else [], dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
            raise ParamError(f"{p}.rotor_xy_m", f"needs (N, 2) rotor positions (m), N >= 3, got {self.rotor_xy_m!r}")
        s = np.asarray(self.spin if self.spin is not None else [], dtype=float)
        if s.shape != (len(xy),) or not np.all(np.abs(s) == 1):
            raise ParamError(f"{p}.spin", f"needs {len(xy)} values +1 (CW) / -1 (CCW), got {self.spin!r}")
        J = np.asarray(self.inertia_kgm2 if self.inertia_kgm2 is not None else [], dtype=float)
        if J.shape != (3,) or not np.all(J > 0):
            raise ParamError(f"{p}.inertia_kgm2", f"needs three positive moments of inertia, got {self.inertia_kgm2!r}")
        _positive(p, "k_moment", self.k_moment)
        if not (isinstance(self.threshold_quantile, (int, float)) and 0 < self.threshold_quantile <= 1):
            raise ParamError(f"{p}.threshold_quantile", f"must be in (0, 1], got {self.threshold_quantile!r}")
        _positive(p, "threshold_scale", self.threshold_scale)
        if self.score_on not in ("latest", "change"):
            raise ParamError(f"{p}.score_on", f"must be 'latest' or 'change', got {self.score_on!r}")
        if self.inputs not in ("rates_and_setpoints", "rate_errors"):
            raise ParamError(f"{p}.inputs", f"must be 'rates_and_setpoints' or 'rate_errors' (window.inputs), "
                                            f"got {self.inputs!r}")

    @property
    def n_motors(self) -> int:
        return len(self.spin)

    def tracking_error(self, X) -> np.ndarray:
        """e = rate - setpoint in rad/s, (n, L, 3), from normalised windows of the model's channels
        (``inputs``: rates and setpoints, or rates and their errors)."""
        X = as_windows(X)
        if X.shape[2] != N_CHANNELS:
            raise ValueError(f"rate_residual needs the {N_CHANNELS} channels, got {X.shape[2]}")
        raw = X.astype(np.float64) * np.asarray(self.std, dtype=np.float64) + np.asarray(self.mean, dtype=np.float64)
        if self.inputs == "rate_errors":
            return raw[:, :, 3:]
        return raw[:, :, :3] - raw[:, :, 3:]

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        X = as_windows(X)
        y, _ = _check_y(X, y, sample_weight)
        healthy = y == 0
        if not healthy.any():
            raise ValueError("rate_residual sets its thresholds on healthy windows; y has no class 0")
        e = self.tracking_error(X[healthy])
        thr = np.quantile(np.abs(e[:, -1, :]), float(self.threshold_quantile), axis=0)
        self.thresholds_rad_s_ = float(self.threshold_scale) * np.maximum(thr, 1e-6)
        self.signatures_ = motor_signatures(self.rotor_xy_m, self.spin, self.k_moment, self.inertia_kgm2)
        self.classes_ = np.arange(self.n_motors + 1)
        return self

    def scores(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(exceedance (n,): max over axes of |e_a| / thr_a at the last step, > 1 means fault;
        cosine (n, N): similarity of the scored error vector with each motor's signature)."""
        check_is_fitted(self)
        e = self.tracking_error(X)
        exceed = np.max(np.abs(e[:, -1, :]) / self.thresholds_rad_s_, axis=1)
        v = e[:, -1, :] if self.score_on == "latest" else e[:, -1, :] - e[:, 0, :]
        cos = v @ self.signatures_.T / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        return exceed, cos

    def predict(self, X):
        exceed, cos = self.scores(X)
        return np.where(exceed > 1.0, np.argmax(cos, axis=1) + 1, 0).astype(np.int64)

    def predict_proba(self, X):
        pred = self.predict(X)
        out = np.zeros((len(pred), self.n_motors + 1))
        out[np.arange(len(pred)), pred] = 1.0
        return out

    def n_parameters(self):
        t = getattr(self, "thresholds_rad_s_", None)
        return None if t is None else int(t.size)


# --------------------------------------------------------------------------- registry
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
