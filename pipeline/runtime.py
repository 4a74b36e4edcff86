"""The detector as it runs on the vehicle: numpy and the standard library only.

``detector.npz`` (written by :func:`pipeline.export.export_detector`) holds the frozen LSTM, the
random forest as flat arrays, the normaliser, the window length and the alarm rule. This module
loads it and classifies windows of P + 1 consecutive 50 Hz steps of the six signals
``[roll_rate, pitch_rate, yaw_rate, roll_rate_sp, pitch_rate_sp, yaw_rate_sp]`` (rad/s), either in
batches (:meth:`Detector.predict_proba`) or one sample at a time (:meth:`Detector.update`), and
reproduces the training-side ``LstmForestDetector.predict_proba`` (torch + scikit-learn) to
float32 rounding. It imports nothing but numpy and the standard library, so the file can be
copied alone to a Raspberry Pi: ``python runtime.py detector.npz`` prints the latency table.

The model (REFERENCE.md section 1): a window is normalised per channel (x - mean) / std, run
through one LSTM layer from a zero state; the features are the final hidden state h_{P+1} (H)
followed by the normalised last step X_T (6); each tree of the forest sends the features to a
leaf (left when ``feature <= threshold``) holding a class distribution, and the forest's
probability is the mean of its trees' leaf distributions.

File layout (format ``hexfdi-lstm-rf``, ``format_version`` 1; every entry is a plain numeric or
fixed-width unicode array, so ``np.load(path, allow_pickle=False)`` reads it):

======================  ================  =====================================================
key                     shape, dtype      meaning
======================  ================  =====================================================
format                  (), <U            "hexfdi-lstm-rf"
format_version          (), int64         1
airframe                (), <U            airframe name, e.g. "typhoon_h480"
n_motors                (), int64         motors of the airframe
P                       (), int64         windows are P + 1 steps
channels                (d,), <U          input signal names, in order (rad/s)
class_labels            (C,), int64       class of each probability column: 0 healthy, i motor i
class_names             (C,), <U          "healthy", "motor_1", ...
norm_mean, norm_std     (d,), float64     per-channel normaliser (rad/s)
lstm_weight_ih          (4H, d), float32  PyTorch layout, gate order i, f, g, o
lstm_weight_hh          (4H, H), float32
lstm_bias_ih            (4H,), float32
lstm_bias_hh            (4H,), float32
forest_node_offsets     (T+1,), int64     nodes of tree t are rows offsets[t]:offsets[t+1]
forest_children_left    (N,), int32       tree-local child index, -1 at a leaf
forest_children_right   (N,), int32
forest_feature          (N,), int32       feature index in [h_1..h_H, X_T[0..d-1]], -2 at a leaf
forest_threshold        (N,), float64     go left when feature <= threshold
forest_leaf_offsets     (T+1,), int64     leaves of tree t (in node order) are rows of ...
forest_leaf_value       (L, C), float64   ... this: the leaf's class distribution
forest_mean_depth       (T,), float64     optional: mean leaf depth over the training samples
alarm_rule              (), <U            "consecutive"
alarm_k                 (), int64         windows in a row naming the same motor
alarm_min_probability   (), float64       ... each with probability >= this
producer                (), <U            optional: versions that wrote the file
======================  ================  =====================================================
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = "hexfdi-lstm-rf"
FORMAT_VERSION = 1
ALARM_RULES = ("consecutive",)
DEFAULT_ALARM = {"rule": "consecutive", "k": 3, "min_probability": 0.0}

__all__ = ["ALARM_RULES", "DEFAULT_ALARM", "Detector", "DetectorFileError", "FORMAT", "FORMAT_VERSION",
           "Verdict", "profile_latency", "sliding_windows"]


class DetectorFileError(ValueError):
    """A detector file cannot be used; ``path`` names it and ``reason`` says why."""

    def __init__(self, path: str, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


@dataclass(slots=True)
class Verdict:
    """The detector's answer after one streaming sample.

    step: index of the sample (0 for the first since the last reset; time = step / 50 Hz).
    warming_up: fewer than P + 1 samples seen, no window yet (cls -1, probability 0).
    cls: the window's class (0 healthy, i motor i); probability: its forest vote share.
    motor: cls when it names a motor, else 0.
    run: windows in a row that named ``motor`` with probability >= the alarm's min_probability.
    alarm: latched (stays True until :meth:`Detector.reset`); alarm_motor: the motor it named
    (0 without alarm); alarm_step: the step it latched at (-1 without alarm);
    steps_since_alarm: step - alarm_step (-1 without alarm).
    """

    step: int
    warming_up: bool
    cls: int
    probability: float
    motor: int
    run: int
    alarm: bool
    alarm_motor: int
    alarm_step: int
    steps_since_alarm: int


class _Alarm:
    """The alarm rule: ``k`` consecutive windows naming the same motor, each with probability
    >= ``min_probability``, latch an alarm for that motor."""

    __slots__ = ("k", "min_probability", "run", "run_motor", "alarm", "alarm_motor", "alarm_step")

    def __init__(self, k: int, min_probability: float):
        self.k = k
        self.min_probability = min_probability
        self.reset()

    def reset(self) -> None:
        self.run = 0
        self.run_motor = 0
        self.alarm = False
        self.alarm_motor = 0
        self.alarm_step = -1

    def verdict(self, step: int, cls: int, prob: float) -> Verdict:
        if cls > 0 and prob >= self.min_probability:
            if cls == self.run_motor:
                self.run += 1
            else:
                self.run_motor = cls
                self.run = 1
        else:
            self.run = 0
            self.run_motor = 0
        if not self.alarm and self.run >= self.k:
            self.alarm = True
            self.alarm_motor = cls
            self.alarm_step = step
        return Verdict(step, False, cls, prob, cls if cls > 0 else 0, self.run, self.alarm, self.alarm_motor,
                       self.alarm_step, step - self.alarm_step if self.alarm else -1)

    def warming(self, step: int) -> Verdict:
        return Verdict(step, True, -1, 0.0, 0, 0, self.alarm, self.alarm_motor, self.alarm_step,
                       step - self.alarm_step if self.alarm else -1)


def sliding_windows(signals: np.ndarray, P: int) -> np.ndarray:
    """All windows (stride 1) of a (n, d) signal sequence: a (n - P, P + 1, d) read-only view."""
    signals = np.asarray(signals)
    if signals.ndim != 2:
        raise ValueError(f"signals must be (n, d), got shape {signals.shape}")
    if len(signals) < P + 1:
        return np.zeros((0, P + 1, signals.shape[1]), dtype=signals.dtype)
    return np.lib.stride_tricks.sliding_window_view(signals, P + 1, axis=0).transpose(0, 2, 1)


# ---------------------------------------------------------------------------------------- loading
_REQUIRED = {
    # key: (dtype kind(s), ndim)
    "format": ("U", 0), "format_version": ("iu", 0), "airframe": ("U", 0), "n_motors": ("iu", 0), "P": ("iu", 0),
    "channels": ("U", 1), "class_labels": ("iu", 1), "class_names": ("U", 1),
    "norm_mean": ("f", 1), "norm_std": ("f", 1),
    "lstm_weight_ih": ("f", 2), "lstm_weight_hh": ("f", 2), "lstm_bias_ih": ("f", 1), "lstm_bias_hh": ("f", 1),
    "forest_node_offsets": ("iu", 1), "forest_children_left": ("iu", 1), "forest_children_right": ("iu", 1),
    "forest_feature": ("iu", 1), "forest_threshold": ("f", 1), "forest_leaf_offsets": ("iu", 1),
    "forest_leaf_value": ("f", 2),
    "alarm_rule": ("U", 0), "alarm_k": ("iu", 0), "alarm_min_probability": ("f", 0),
}


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of the archive, read eagerly (so a truncated member fails here, not later)."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
        if magic != b"PK\x03\x04":
            what = "a single .npy array" if magic == b"\x93NUM" else "no zip header" if magic else "empty file"
            raise DetectorFileError(str(path), f"not an .npz archive ({what})")
        data = np.load(path, allow_pickle=False)
        with data:
            return {k: np.asarray(data[k]) for k in data.files}
    except (FileNotFoundError, DetectorFileError):
        raise
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise DetectorFileError(str(path), "holds object (pickled) arrays; a detector file holds only "
                                               "numeric and unicode arrays") from e
        raise DetectorFileError(str(path), f"not a readable .npz archive ({type(e).__name__}: {e})") from e
    except Exception as e:  # zipfile.BadZipFile, zlib.error, EOFError, OSError, ...: truncated or corrupt
        raise DetectorFileError(str(path), f"not a readable .npz archive, truncated or corrupt? "
                                           f"({type(e).__name__}: {e})") from e


def _check_arrays(a: dict[str, np.ndarray], src: str) -> None:
    """Validate keys, dtypes, shapes and the forest's structure; raise DetectorFileError."""
    def bad(reason: str):
        raise DetectorFileError(src, reason)

    if "format_version" not in a or "format" not in a:
        bad("not a hexfdi detector file (no 'format' / 'format_version' entry)")
    if a["format"].dtype.kind != "U" or str(a["format"]) != FORMAT:
        bad(f"format is {a['format']!r}, expected {FORMAT!r}")
    if a["format_version"].dtype.kind not in "iu" or a["format_version"].ndim != 0:
        bad("format_version must be an integer scalar")
    version = int(a["format_version"])
    if version != FORMAT_VERSION:
        newer = " (written by a newer hexfdi; update runtime.py)" if version > FORMAT_VERSION else ""
        bad(f"format_version {version} is not supported, this runtime reads version {FORMAT_VERSION}{newer}")
    for key, (kinds, ndim) in _REQUIRED.items():
        if key not in a:
            bad(f"missing entry {key!r}")
        if a[key].dtype.kind not in kinds or a[key].ndim != ndim:
            bad(f"entry {key!r} has dtype {a[key].dtype} and {a[key].ndim} dimensions, "
                f"expected kind {kinds!r} and {ndim} dimensions")
    P = int(a["P"])
    d = len(a["channels"])
    wih, whh = a["lstm_weight_ih"], a["lstm_weight_hh"]
    H = whh.shape[1]
    if P < 0:
        bad(f"P must be >= 0, got {P}")
    if H < 1 or wih.shape != (4 * H, d) or whh.shape != (4 * H, H):
        bad(f"LSTM weights have shapes weight_ih {wih.shape}, weight_hh {whh.shape}; expected (4H, {d}) "
            f"and (4H, H) for {d} channels")
    for key in ("lstm_bias_ih", "lstm_bias_hh"):
        if a[key].shape != (4 * H,):
            bad(f"{key} has shape {a[key].shape}, expected ({4 * H},)")
    for key in ("lstm_weight_ih", "lstm_weight_hh", "lstm_bias_ih", "lstm_bias_hh", "norm_mean", "norm_std"):
        if not np.all(np.isfinite(a[key])):
            bad(f"{key} holds non-finite values")
    for key in ("norm_mean", "norm_std"):
        if a[key].shape != (d,):
            bad(f"{key} has shape {a[key].shape}, expected ({d},)")
    if not np.all(a["norm_std"] > 0):
        bad("norm_std must be > 0")
    labels, names = a["class_labels"], a["class_names"]
    C = len(labels)
    n_motors = int(a["n_motors"])
    if C < 1 or names.shape != (C,):
        bad(f"class_labels {labels.shape} and class_names {names.shape} must be (C,) with C >= 1")
    if len(np.unique(labels)) != C or labels.min() < 0 or labels.max() > n_motors:
        bad(f"class_labels must be distinct values in 0..n_motors ({n_motors}), got {labels.tolist()}")
    no, lo = a["forest_node_offsets"].astype(np.int64), a["forest_leaf_offsets"].astype(np.int64)
    T = len(no) - 1
    N = int(no[-1]) if T >= 0 else 0
    if T < 1 or lo.shape != (T + 1,) or no[0] != 0 or lo[0] != 0 or np.any(np.diff(no) < 1) or np.any(np.diff(lo) < 1):
        bad("forest_node_offsets / forest_leaf_offsets must be (T+1,) increasing from 0 with T >= 1 trees")
    for key in ("forest_children_left", "forest_children_right", "forest_feature", "forest_threshold"):
        if a[key].shape != (N,):
            bad(f"{key} has shape {a[key].shape}, expected ({N},) (forest_node_offsets[-1])")
    if a["forest_leaf_value"].shape != (int(lo[-1]), C):
        bad(f"forest_leaf_value has shape {a['forest_leaf_value'].shape}, expected ({int(lo[-1])}, {C})")
    if not np.all(np.isfinite(a["forest_leaf_value"])) or np.any(a["forest_leaf_value"] < 0):
        bad("forest_leaf_value must be finite and >= 0")
    left = a["forest_children_left"].astype(np.int64)
    right = a["forest_children_right"].astype(np.int64)
    feat = a["forest_feature"].astype(np.int64)
    leaf = left == -1
    local = np.arange(N) - np.repeat(no[:-1], np.diff(no))
    size = np.repeat(np.diff(no), np.diff(no))
    inner = ~leaf
    # children come after their parent (as scikit-learn builds trees): no cycles, traversal ends
    if np.any(right[leaf] != -1) or np.any((left[inner] <= local[inner]) | (left[inner] >= size[inner])) \
            or np.any((right[inner] <= local[inner]) | (right[inner] >= size[inner])):
        bad("forest children indices are out of range (each child must follow its parent in its tree)")
    if np.any((feat[inner] < 0) | (feat[inner] >= H + d)):
        bad(f"forest_feature must index the {H + d} features [h | X_T] at internal nodes")
    if not np.all(np.isfinite(a["forest_threshold"][inner])):
        bad("forest_threshold holds non-finite values at internal nodes")
    leaves_per_tree = np.add.reduceat(leaf.astype(np.int64), no[:-1])
    if not np.array_equal(leaves_per_tree, np.diff(lo)):
        bad("forest_leaf_offsets do not match the leaves (children_left == -1) of each tree")
    if str(a["alarm_rule"]) not in ALARM_RULES:
        bad(f"alarm_rule {str(a['alarm_rule'])!r} is not one of {ALARM_RULES}")
    if int(a["alarm_k"]) < 1 or not 0.0 <= float(a["alarm_min_probability"]) <= 1.0:
        bad("alarm_k must be >= 1 and alarm_min_probability in [0, 1]")


def _check_alarm(alarm: dict) -> dict:
    out = dict(alarm)
    unknown = set(out) - set(DEFAULT_ALARM)
    if unknown:
        raise ValueError(f"alarm: unknown keys {sorted(unknown)}; known: {sorted(DEFAULT_ALARM)}")
    if out.get("rule", "consecutive") not in ALARM_RULES:
        raise ValueError(f"alarm.rule must be one of {ALARM_RULES}, got {out['rule']!r}")
    if "k" in out and (int(out["k"]) != out["k"] or int(out["k"]) < 1):
        raise ValueError(f"alarm.k must be an integer >= 1, got {out['k']!r}")
    if "min_probability" in out and not 0.0 <= float(out["min_probability"]) <= 1.0:
        raise ValueError(f"alarm.min_probability must be in [0, 1], got {out['min_probability']!r}")
    return out


def _round_down_f32(t: np.ndarray) -> np.ndarray:
    """Largest float32 <= t: for a float32 x, ``x <= t`` exactly when ``x <= _round_down_f32(t)``."""
    t32 = t.astype(np.float32)
    up = t32.astype(np.float64) > t
    t32[up] = np.nextafter(t32[up], np.float32(-np.inf))
    return t32


# --------------------------------------------------------------------------------------- detector
class Detector:
    """The exported LSTM + forest detector (numpy only). Build with :meth:`load`.

    Batch: :meth:`predict_proba` / :meth:`predict` on raw windows (n, P + 1, 6) in rad/s.
    Streaming: :meth:`update` with one 50 Hz sample (6,) at a time, :meth:`reset` between flights;
    :meth:`scan` gives the same verdicts for a whole recorded sequence at batch speed.

    Arithmetic: the LSTM runs in float32 (as the float32 torch reference), normalisation in float64
    then rounded to float32 (as ``Normalizer.transform``), the forest compares the float32 features
    exactly with its float64 thresholds and averages its trees' leaf distributions in float64.
    """

    def __init__(self, arrays: dict[str, np.ndarray], source: str = "<arrays>", alarm: dict | None = None):
        arrays = {str(k): np.asarray(v) for k, v in arrays.items()}
        _check_arrays(arrays, source)
        self.source = source
        self.file_bytes: int | None = None
        self._arrays = arrays
        a = arrays
        self.format_version = int(a["format_version"])
        self.airframe = str(a["airframe"])
        self.n_motors = int(a["n_motors"])
        self.P = int(a["P"])
        self.window_length = self.P + 1
        self.channels = [str(c) for c in a["channels"]]
        self.n_inputs = len(self.channels)
        self.classes_ = a["class_labels"].astype(np.int64)
        self.class_names = [str(c) for c in a["class_names"]]
        self.n_classes = len(self.classes_)
        self.producer = str(a.get("producer", ""))
        cfg = {"rule": str(a["alarm_rule"]), "k": int(a["alarm_k"]),
               "min_probability": float(a["alarm_min_probability"])}
        if alarm:
            cfg.update(_check_alarm(alarm))
        self.alarm_config = {"rule": cfg["rule"], "k": int(cfg["k"]), "min_probability": float(cfg["min_probability"])}

        # ---- normaliser (float64, as Normalizer.transform)
        self._mean = a["norm_mean"].astype(np.float64)
        self._std = a["norm_std"].astype(np.float64)

        # ---- LSTM: gates reordered to [i, f, o, g]; the sigmoid gates' rows halved (exact), so that
        # one tanh over all gates gives sigmoid(z) = 0.5 + 0.5 tanh(z / 2) and tanh(g).
        H = a["lstm_weight_hh"].shape[1]
        self.hidden_size = H
        perm = np.r_[0:2 * H, 3 * H:4 * H, 2 * H:3 * H]
        scale = np.ones((4 * H, 1), np.float32)
        scale[:3 * H] = 0.5
        wih = a["lstm_weight_ih"].astype(np.float32)[perm] * scale
        whh = a["lstm_weight_hh"].astype(np.float32)[perm] * scale
        bias = (a["lstm_bias_ih"].astype(np.float32) + a["lstm_bias_hh"].astype(np.float32))[perm] * scale[:, 0]
        self._Wih = np.ascontiguousarray(wih)          # (4H, d)   for one sample: W x
        self._WihT = np.ascontiguousarray(wih.T)       # (d, 4H)   for batches: X W^T
        self._WhhT = np.ascontiguousarray(whh.T)       # (H, 4H)
        self._bias = np.ascontiguousarray(bias)        # (4H,)

        # ---- forest, global node arrays for batches (vectorised over windows and trees)
        no = a["forest_node_offsets"].astype(np.int64)
        lo = a["forest_leaf_offsets"].astype(np.int64)
        self.n_trees = T = len(no) - 1
        self.n_tree_nodes = int(no[-1])
        self.n_leaves = int(lo[-1])
        left = a["forest_children_left"].astype(np.int64)
        right = a["forest_children_right"].astype(np.int64)
        feat = a["forest_feature"].astype(np.int64)
        thr = a["forest_threshold"].astype(np.float64)
        is_leaf = left == -1
        tree_of = np.repeat(np.arange(T), np.diff(no))
        g_left = np.where(is_leaf, np.arange(self.n_tree_nodes), left + no[tree_of])
        g_right = np.where(is_leaf, np.arange(self.n_tree_nodes), right + no[tree_of])
        self._roots = no[:-1].copy()
        self._g_left, self._g_right = g_left.astype(np.intp), g_right.astype(np.intp)
        self._g_feat = np.where(is_leaf, 0, feat).astype(np.intp)
        self._g_thr32 = _round_down_f32(np.where(is_leaf, 0.0, thr))
        self._g_leaf = is_leaf
        leaf_row = np.cumsum(is_leaf) - 1                          # node -> its row in forest_leaf_value
        self._g_leaf_row = np.where(is_leaf, leaf_row, -1).astype(np.intp)
        self._leaf_value = np.ascontiguousarray(a["forest_leaf_value"], dtype=np.float64)
        self._roots_leaf = is_leaf[self._roots]
        depth = np.zeros(self.n_tree_nodes, np.int64)
        level, frontier = 0, self._roots[~self._roots_leaf]
        while frontier.size:                                         # one level of all trees at a time
            level += 1
            children = np.concatenate([g_left[frontier], g_right[frontier]])
            depth[children] = level
            frontier = children[~is_leaf[children]]
        self.tree_max_depth = np.maximum.reduceat(depth, no[:-1]).astype(np.int64)
        self.tree_mean_depth = (a["forest_mean_depth"].astype(np.float64) if "forest_mean_depth" in a
                                and a["forest_mean_depth"].shape == (T,) else None)

        # ---- forest as nested Python tuples for one window: an internal node is (feature,
        # threshold, left node, right node), a leaf (-1, 0.0, ((class column, value), ...) for its
        # non-zero class values, None); built bottom-up since children follow their parents.
        fl, tl, ll, rl = feat.tolist(), thr.tolist(), left.tolist(), right.tolist()
        lv, rows = self._leaf_value.tolist(), leaf_row.tolist()
        self._tree_roots = []
        for t in range(T):
            o = int(no[t])
            nodes: list = [None] * (int(no[t + 1]) - o)
            for j in range(len(nodes) - 1, -1, -1):
                n = o + j
                if ll[n] == -1:
                    nodes[j] = (-1, 0.0, tuple((k, v) for k, v in enumerate(lv[rows[n]]) if v != 0.0), None)
                else:
                    nodes[j] = (fl[n], tl[n], nodes[ll[n]], nodes[rl[n]])
            self._tree_roots.append(nodes[0])

        self._init_stream()

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(cls, path: str | os.PathLike, alarm: dict | None = None) -> "Detector":
        """Load ``detector.npz``; ``alarm`` overrides the file's alarm rule (keys k, min_probability).

        Raises FileNotFoundError for a missing file and :class:`DetectorFileError` (a ValueError)
        naming the file and the problem for a corrupt, truncated, foreign or wrong-version file."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such detector file")
        arrays = _read_npz(p)
        self = cls(arrays, source=str(p), alarm=alarm)
        self.file_bytes = p.stat().st_size
        return self

    # ------------------------------------------------------------------ sizes and cost
    @property
    def n_lstm_parameters(self) -> int:
        """4H d + 4H H + 8H (weight_ih, weight_hh, bias_ih, bias_hh)."""
        H, d = self.hidden_size, self.n_inputs
        return 4 * H * d + 4 * H * H + 8 * H

    @property
    def n_forest_parameters(self) -> int:
        """2 per internal node (feature, threshold) + C per leaf (its class distribution)."""
        return 2 * (self.n_tree_nodes - self.n_leaves) + self.n_classes * self.n_leaves

    @property
    def n_parameters(self) -> int:
        """LSTM parameters + forest parameters (see :attr:`n_lstm_parameters`, :attr:`n_forest_parameters`)."""
        return self.n_lstm_parameters + self.n_forest_parameters

    @property
    def nbytes(self) -> int:
        """Bytes of the model's arrays as stored, uncompressed (the file is smaller: :attr:`file_bytes`)."""
        return int(sum(v.nbytes for v in self._arrays.values()))

    def flops_per_window(self, comparisons: str = "max") -> int:
        """Arithmetic per window: 2 x LSTM multiply-adds + tree comparisons.

        LSTM multiply-adds as the runtime does them: (P + 1) 4H d for the inputs + P 4H H for the
        recurrence (the first step starts from the zero state, so it has none). Comparisons: the
        sum over trees of the tree's depth (``"max"``, the worst case) or of its mean leaf depth over
        the training samples (``"mean"``, when the file has it). The gate nonlinearities and the
        element-wise cell update (about 10 H operations per step) are not counted."""
        H, d, P = self.hidden_size, self.n_inputs, self.P
        macs = (P + 1) * 4 * H * d + P * 4 * H * H
        if comparisons == "max":
            comp = int(self.tree_max_depth.sum())
        elif comparisons == "mean":
            if self.tree_mean_depth is None:
                raise ValueError(f"{self.source}: the file holds no forest_mean_depth")
            comp = int(round(float(self.tree_mean_depth.sum())))
        else:
            raise ValueError(f"comparisons must be 'max' or 'mean', got {comparisons!r}")
        return 2 * macs + comp

    def summary(self) -> dict:
        """Sizes and settings, JSON-ready."""
        return {"source": self.source, "format_version": self.format_version, "airframe": self.airframe,
                "n_motors": self.n_motors, "P": self.P, "hidden_size": self.hidden_size,
                "n_trees": self.n_trees, "n_tree_nodes": self.n_tree_nodes, "n_leaves": self.n_leaves,
                "max_depth": int(self.tree_max_depth.max()), "classes": self.classes_.tolist(),
                "n_parameters": self.n_parameters, "n_lstm_parameters": self.n_lstm_parameters,
                "nbytes": self.nbytes, "file_bytes": self.file_bytes,
                "flops_per_window": self.flops_per_window(), "alarm": dict(self.alarm_config)}

    def __repr__(self) -> str:
        return (f"Detector({self.source!r}, H={self.hidden_size}, P={self.P}, trees={self.n_trees}, "
                f"nodes={self.n_tree_nodes}, classes={self.classes_.tolist()})")

    # ------------------------------------------------------------------ batch inference
    def normalize(self, windows_raw: np.ndarray) -> np.ndarray:
        """(x - mean) / std per channel, float64 then float32 (as ``Normalizer.transform``)."""
        return ((np.asarray(windows_raw, dtype=np.float64) - self._mean) / self._std).astype(np.float32)

    def _as_windows(self, windows: np.ndarray, normalized: bool) -> np.ndarray:
        X = np.asarray(windows)
        L, d = self.window_length, self.n_inputs
        if X.ndim != 3 or X.shape[1:] != (L, d):
            raise ValueError(f"windows must be (n, {L}, {d}) (P + 1 = {L} steps of {self.channels}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("windows hold non-finite values (NaN or inf)")
        return np.asarray(X, dtype=np.float32) if normalized else self.normalize(X)

    def _encode(self, Xn: np.ndarray) -> np.ndarray:
        """Final hidden state of each normalised window (n, L, d) float32, from a zero state."""
        n, H = len(Xn), self.hidden_size
        H3 = 3 * H
        xp = np.matmul(Xn, self._WihT)                     # (n, L, 4H): every step's input projection
        xp += self._bias
        G = np.empty((n, 4 * H), np.float32)
        tmp = np.empty((n, H), np.float32)
        c = np.empty((n, H), np.float32)
        h = np.empty((n, H), np.float32)
        for t in range(self.window_length):
            if t == 0:
                G[...] = xp[:, 0]
            else:
                np.matmul(h, self._WhhT, out=G)
                G += xp[:, t]
            np.tanh(G, out=G)
            s = G[:, :H3]
            s *= 0.5
            s += 0.5
            if t == 0:
                np.multiply(G[:, :H], G[:, H3:], out=c)            # c = i g
            else:
                np.multiply(G[:, H:2 * H], c, out=c)               # c = f c + i g
                np.multiply(G[:, :H], G[:, H3:], out=tmp)
                c += tmp
            np.tanh(c, out=tmp)
            np.multiply(G[:, 2 * H:H3], tmp, out=h)                # h = o tanh(c)
        return h

    def features(self, windows: np.ndarray, normalized: bool = False, chunk: int = 1024) -> np.ndarray:
        """[h_{P+1} | X_T] (n, H + d) float32, the forest's input; windows raw rad/s unless ``normalized``."""
        Xn = self._as_windows(windows, normalized)
        out = np.empty((len(Xn), self.hidden_size + self.n_inputs), np.float32)
        for i in range(0, len(Xn), chunk):
            out[i:i + chunk, :self.hidden_size] = self._encode(Xn[i:i + chunk])
        out[:, self.hidden_size:] = Xn[:, -1]
        return out

    def _forest_leaves(self, F: np.ndarray) -> np.ndarray:
        """Global leaf node of each (window, tree): (n, T), vectorised over all pairs still descending."""
        n, nf = F.shape
        T = self.n_trees
        node = np.tile(self._roots, n)                               # pair p = window p // T, tree p % T
        base = np.repeat(np.arange(n, dtype=np.intp) * nf, T)
        flat = np.ascontiguousarray(F).ravel()
        act = np.flatnonzero(~np.tile(self._roots_leaf, n))
        feat, thr, gl, gr, leaf = self._g_feat, self._g_thr32, self._g_left, self._g_right, self._g_leaf
        while act.size:
            g = node[act]
            go_left = flat[base[act] + feat[g]] <= thr[g]
            g = np.where(go_left, gl[g], gr[g])
            node[act] = g
            act = act[~leaf[g]]
        return node.reshape(n, T)

    def _forest_proba(self, F: np.ndarray) -> np.ndarray:
        rows = self._g_leaf_row[self._forest_leaves(F)]             # (n, T)
        vals = self._leaf_value[rows]                                # (n, T, C)
        proba = vals[:, 0].copy()
        for t in range(1, self.n_trees):                             # tree order, as scikit-learn sums
            proba += vals[:, t]
        proba /= self.n_trees
        return proba

    def predict_proba(self, windows: np.ndarray, normalized: bool = False, chunk: int = 1024) -> np.ndarray:
        """Class probabilities (n, C), columns :attr:`classes_`, of windows (n, P + 1, 6).

        Windows are raw rates in rad/s in the order of :attr:`channels`, normalised here; pass
        ``normalized=True`` for windows already normalised with this detector's normaliser."""
        Xn = self._as_windows(windows, normalized)
        out = np.empty((len(Xn), self.n_classes), np.float64)
        H = self.hidden_size
        for i in range(0, len(Xn), chunk):
            part = Xn[i:i + chunk]
            F = np.empty((len(part), H + self.n_inputs), np.float32)
            F[:, :H] = self._encode(part)
            F[:, H:] = part[:, -1]
            out[i:i + chunk] = self._forest_proba(F)
        return out

    def predict(self, windows: np.ndarray, normalized: bool = False) -> np.ndarray:
        """Class of each window (n,): 0 healthy, i motor i."""
        return self.classes_[np.argmax(self.predict_proba(windows, normalized), axis=1)]

    def scan(self, signals: np.ndarray) -> list[Verdict]:
        """Verdicts for a recorded sequence (n, 6) of raw samples, as a fresh stream of :meth:`update`
        calls would give them (window classification in batches; the streaming state is untouched)."""
        signals = np.asarray(signals)
        if signals.ndim != 2 or signals.shape[1] != self.n_inputs:
            raise ValueError(f"signals must be (n, {self.n_inputs}) samples of {self.channels}, got {signals.shape}")
        W = sliding_windows(signals, self.P)
        proba = self.predict_proba(W) if len(W) else np.zeros((0, self.n_classes))
        k = np.argmax(proba, axis=1)
        cls = self.classes_[k].tolist()
        prob = proba[np.arange(len(k)), k].tolist()
        alarm = _Alarm(self.alarm_config["k"], self.alarm_config["min_probability"])
        out = [alarm.warming(s) for s in range(min(self.P, len(signals)))]
        out += [alarm.verdict(self.P + j, c, p) for j, (c, p) in enumerate(zip(cls, prob))]
        return out

    # ------------------------------------------------------------------ streaming
    def _init_stream(self) -> None:
        """Buffers for :meth:`update`, allocated once.

        Streaming keeps the LSTM chains in flight: the chain started j samples ago has seen j
        samples. Each new sample advances the P chains and starts a new one from the zero state in
        one product per gate, (P + 1) x H @ H x H (the new chain is a zero row: one weight pass
        serves all rows, BLAS being bound by streaming the weights); the oldest chain has then seen
        P + 1 samples and its hidden state is the window's h_{P+1} -- the numbers of running the
        window from a zero state, at about a third of the cost. Gates are stored gate-major,
        (4, P + 1, H), so every element-wise operation runs on contiguous memory. Two state buffers
        of P + 2 rows alternate: rows 1..P + 1 of the previous one are the GEMM's input (the last
        row always zero), rows 0..P of the next one its output, row 0 the finished window."""
        H, P, d = self.hidden_size, self.P, self.n_inputs
        self._mean_list, self._std_list = self._mean.tolist(), self._std.tolist()
        self._xn = np.empty(d, np.float32)
        self._xp4 = np.empty((4, 1, H), np.float32)
        self._xp_flat = self._xp4.reshape(4 * H)
        self._G4 = np.zeros((4, P + 1, H), np.float32)
        self._tmp = np.empty((P + 1, H), np.float32)
        self._hb = [np.zeros((P + 2, H), np.float32) for _ in range(2)]
        self._cb = [np.zeros((P + 2, H), np.float32) for _ in range(2)]
        whhT = self._WhhT
        self._Whh4 = [np.ascontiguousarray(whhT[:, k * H:(k + 1) * H]) for k in range(4)]   # (H, H) per gate
        G4 = self._G4
        self._g_views = (G4[:3], G4[0], G4[1], G4[2], G4[3])
        self._gemm = [(self._Whh4[k], G4[k]) for k in range(4)]
        self._s_views = []
        for p in (0, 1):
            q = 1 - p
            self._s_views.append((self._hb[p][1:P + 2], self._cb[p][1:P + 2],
                                  self._cb[q][:P + 1], self._hb[q][:P + 1], self._hb[q][0]))
        self._acc = [0.0] * self.n_classes
        self._labels = self.classes_.tolist()
        self._class_range = range(self.n_classes)
        self._alarm = _Alarm(self.alarm_config["k"], self.alarm_config["min_probability"])
        self.reset()

    def reset(self) -> None:
        """Forget the stream (samples, chains, alarm): call between flights."""
        for b in self._hb + self._cb:
            b.fill(0.0)
        self._proba = [0.0] * self.n_classes
        self._parity = 0
        self._step = -1
        self._alarm.reset()

    @property
    def last_proba(self) -> np.ndarray:
        """Class probabilities (C,) of the last streamed window (zeros before the first)."""
        return np.array(self._proba, dtype=np.float64)

    def update(self, sample) -> Verdict:
        """Feed one 50 Hz sample (6 raw values, rad/s, in the order of :attr:`channels`).

        Returns a warming-up verdict until P + 1 samples are in, then the verdict on the window
        of the last P + 1 samples with the alarm rule applied. Raises ValueError for a sample of the
        wrong length or with NaN / inf (the stream is then left as it was)."""
        if type(sample) is np.ndarray:
            sample = sample.tolist()
        if len(sample) != self.n_inputs:
            raise ValueError(f"a sample holds {self.n_inputs} values {self.channels}, got {len(sample)}")
        # (x - mean) / std in float64 (Python floats are IEEE doubles), then rounded to float32
        x = [(v - m) / s for v, m, s in zip(sample, self._mean_list, self._std_list)]
        if not math.isfinite(sum(x)):
            raise ValueError(f"sample {list(sample)} holds non-finite values")
        xn = self._xn
        xn[:] = x
        xp = self._xp_flat
        np.dot(self._Wih, xn, out=xp)
        np.add(xp, self._bias, out=xp)
        # advance the P chains in flight and start a new one (the zero last row)
        h_prev, c_prev, c_next, h_next, h_done = self._s_views[self._parity]
        G4 = self._G4
        for w, out in self._gemm:
            np.dot(h_prev, w, out=out)
        np.add(G4, self._xp4, out=G4)
        np.tanh(G4, out=G4)
        g_sig, g_i, g_f, g_o, g_g = self._g_views
        np.multiply(g_sig, 0.5, out=g_sig)
        np.add(g_sig, 0.5, out=g_sig)
        tmp = self._tmp
        np.multiply(g_f, c_prev, out=c_next)
        np.multiply(g_i, g_g, out=tmp)
        np.add(c_next, tmp, out=c_next)
        np.tanh(c_next, out=tmp)
        np.multiply(g_o, tmp, out=h_next)
        self._parity ^= 1
        self._step += 1
        step = self._step
        if step < self.P:
            return self._alarm.warming(step)
        # forest on [h_{P+1} | X_T]: sum the leaves' class values in tree order, then / T
        f = h_done.tolist()
        f.extend(xn.tolist())
        acc = self._acc
        for c in self._class_range:
            acc[c] = 0.0
        for node in self._tree_roots:
            fi, th, le, ri = node
            while fi >= 0:
                fi, th, le, ri = le if f[fi] <= th else ri
            for c, v in le:
                acc[c] += v
        T = self.n_trees
        p = self._proba = [a / T for a in acc]
        k = max(self._class_range, key=p.__getitem__)
        return self._alarm.verdict(step, self._labels[k], p[k])


# ------------------------------------------------------------------------------------ profiling
def profile_latency(det: Detector, n_windows: int = 1000, batch_size: int = 1000, seed: int = 0,
                    repeats: int = 3) -> dict:
    """Latency table on synthetic samples (numpy only, the calling thread only; BLAS may use
    more threads for batches unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS are 1).

    Streaming: per-:meth:`Detector.update` wall time over ``n_windows`` windows after warm-up, in
    microseconds (mean, p50, p90, p99, max). Batch: the best of ``repeats`` runs of
    :meth:`Detector.predict_proba` on ``batch_size`` windows, as windows per second and
    microseconds per window. Samples are Gaussian with the normaliser's mean and std."""
    rng = np.random.default_rng(seed)
    n_samples = n_windows + det.P + 20
    samples = (rng.standard_normal((n_samples, det.n_inputs)) * det._std + det._mean).astype(np.float32)
    det.reset()
    clock = time.perf_counter_ns
    times = []
    for j in range(n_samples):
        row = samples[j]
        t0 = clock()
        det.update(row)
        t1 = clock()
        if j >= det.P + 20:
            times.append(t1 - t0)
    det.reset()
    us = np.asarray(times, np.float64) / 1e3
    W = sliding_windows(samples, det.P)[:batch_size]
    W = np.ascontiguousarray(np.resize(W, (batch_size,) + W.shape[1:]))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        det.predict_proba(W)
        best = min(best, time.perf_counter() - t0)
    return {"streaming_us": {"mean": float(us.mean()), "p50": float(np.percentile(us, 50)),
                             "p90": float(np.percentile(us, 90)), "p99": float(np.percentile(us, 99)),
                             "max": float(us.max()), "n": int(len(us))},
            "batch": {"windows": batch_size, "seconds": best, "windows_per_s": batch_size / best,
                      "us_per_window": best / batch_size * 1e6},
            "flops_per_window": det.flops_per_window(),
            "python": sys.version.split()[0], "numpy": np.__version__}


def main(argv: list[str] | None = None) -> int:
    """``python runtime.py detector.npz``: the model's summary and latency table."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or argv[0] in ("-h", "--help"):
        print("usage: python runtime.py DETECTOR.npz", file=sys.stderr)
        return 2
    try:
        det = Detector.load(argv[0])
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    s = det.summary()
    print(f"{s['source']}: H={s['hidden_size']} P={s['P']} trees={s['n_trees']} nodes={s['n_tree_nodes']} "
          f"params={s['n_parameters']} file={s['file_bytes']} B flops/window={s['flops_per_window']}")
    r = profile_latency(det)
    st, b = r["streaming_us"], r["batch"]
    print("| mode | mean | p50 | p90 | p99 | max |\n|---|---|---|---|---|---|")
    print(f"| streaming update, us/window | {st['mean']:.1f} | {st['p50']:.1f} | {st['p90']:.1f} | "
          f"{st['p99']:.1f} | {st['max']:.1f} |")
    print(f"\nbatch of {b['windows']}: {b['us_per_window']:.1f} us/window, {b['windows_per_s']:.0f} windows/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
