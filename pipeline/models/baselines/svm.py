"""The SVM baseline: an RBF SVC on the flattened window, fitted on a stratified subsample of large
training sets, scored with BLAS in cache-sized chunks (the same values as libsvm's per-window loop
up to ~1e-12)."""

from __future__ import annotations

import contextlib

import numpy as np
from sklearn.svm import SVC
from sklearn.utils.validation import check_is_fitted

try:  # the ovo -> ovr transform SVC.decision_function itself applies (private, so guarded)
    from sklearn.utils.multiclass import _ovr_decision_function
except ImportError:  # pragma: no cover - then SvmBaseline always uses SVC.decision_function
    _ovr_decision_function = None
try:  # a dependency of scikit-learn
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None

from pipeline.common.errors import ParamError
from pipeline.models.baselines.base import (_Baseline, _check_y, _positive, _softmax, flatten_windows,
                                            stratified_subsample)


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
    Not SVC(probability=True): it runs an internal 5-fold CV (about 5x the fit time) and
    its probabilities can disagree with ``predict``.

    Scoring: ``decision_function`` (so ``predict_proba`` and ``predict``) on ``_fast_min_rows``
    windows or more of a multiclass RBF model computes the kernel with BLAS in chunks
    (:func:`_rbf_ovr_decision_function`, about 10x faster than libsvm's per-window loop, same
    values up to ~1e-12); fewer windows, another kernel, two classes or non-finite input go to
    ``SVC.decision_function`` (libsvm).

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
