"""The forest baselines on the flattened window: sklearn's random forest, and the thesis's two-stage
rotation forest (aeon), whose predict_proba runs every tree chunk by chunk (the same numbers as
aeon's, cache-sized)."""

from __future__ import annotations

import numpy as np
from sklearn.tree import DecisionTreeClassifier
from sklearn.utils.validation import check_is_fitted

from pipeline.common.errors import ParamError
from pipeline.models.baselines.base import _Baseline, _check_y, _positive, flatten_windows, stratified_subsample
from pipeline.models.hybrid import make_forest, tree_nodes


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
