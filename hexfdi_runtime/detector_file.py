"""The detector file ``detector.npz``: its format and version, reading it, and every check of
its entries, each failing with a :class:`DetectorFileError` that names the file and the problem.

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
input_transform         (), <U            optional: the model's channels from the samples:
                                          "rates_and_setpoints" (default) or "rate_errors"
                                          (channels 3..5 become rate - setpoint)
norm_mean, norm_std     (d,), float64     per-channel normaliser of those channels (rad/s)
lstm_weight_ih          (4H, d), float32  PyTorch layout, gate order i, f, g, o
lstm_weight_hh          (4H, H), float32
lstm_bias_ih            (4H,), float32
lstm_bias_hh            (4H,), float32
forest_node_offsets     (T+1,), int64     nodes of tree t are rows offsets[t]:offsets[t+1]
forest_children_left    (N,), int32       tree-local child index, -1 at a leaf
forest_children_right   (N,), int32
context_error_tau_s     (k,), float64     optional: time constants (s) of the error averages in c
context_noise_tau_s     (m,), float64     optional: time constants (s) of the noise levels in c
forest_feature          (N,), int32       feature index in [h_1..h_H, X_T[0..d-1], c[0..3(k+m)-1]],
                                          -2 at a leaf
forest_threshold        (N,), float64     go left when feature <= threshold
forest_leaf_offsets     (T+1,), int64     leaves of tree t (in node order) are rows of ...
forest_leaf_value       (L, C), float64   ... this: the leaf's class distribution
forest_mean_depth       (T,), float64     optional: mean leaf depth over the training samples
alarm_rule              (), <U            "consecutive"
alarm_k                 (), int64         windows in a row naming the same motor
alarm_min_probability   (), float64       ... each with probability >= this
alarm_startup_s         (), float64       optional (0): windows ending in the first this many s of a sequence
                                          name no motor for the rule (take-off; the context's start-up)
producer                (), <U            optional: versions that wrote the file
======================  ================  =====================================================

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .alarm import ALARM_RULES

FORMAT = "hexfdi-lstm-rf"
FORMAT_VERSION = 1


class DetectorFileError(ValueError):
    """A detector file cannot be used; ``path`` names it and ``reason`` says why."""

    def __init__(self, path: str, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")



REQUIRED = {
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


INPUT_TRANSFORMS = ("rates_and_setpoints", "rate_errors")   # as pipeline.prep.windowing.INPUTS


def read_npz(path: Path) -> dict[str, np.ndarray]:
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


def check_arrays(a: dict[str, np.ndarray], src: str) -> None:
    """Validate keys, dtypes, shapes and the forest's structure; raise DetectorFileError."""
    def bad(reason: str):
        raise DetectorFileError(src, reason)

    _check_format(a, bad)
    _check_entries(a, bad)
    d, H = _check_lstm(a, bad)
    C = _check_classes(a, bad)
    _check_forest(a, bad, d, H, C)
    _check_alarm(a, bad)


def _check_format(a: dict[str, np.ndarray], bad) -> None:
    """The file says it is a hexfdi detector (``format``) of the version this runtime reads."""
    if "format_version" not in a or "format" not in a:
        bad("not a hexfdi detector file (no 'format' / 'format_version' entry)")
    if a["format"].dtype.kind != "U" or str(a["format"]) != FORMAT:
        bad(f"format is {a['format']!r}, expected {FORMAT!r}")
    if a["format_version"].dtype.kind not in "iu" or a["format_version"].ndim != 0:
        bad("format_version must be an integer scalar")
    version = int(a["format_version"])
    if version != FORMAT_VERSION:
        newer = " (written by a newer hexfdi; update hexfdi-runtime)" if version > FORMAT_VERSION else ""
        bad(f"format_version {version} is not supported, this runtime reads version {FORMAT_VERSION}{newer}")


def _check_entries(a: dict[str, np.ndarray], bad) -> None:
    """Every :data:`REQUIRED` entry is there, with its dtype kind and number of dimensions."""
    for key, (kinds, ndim) in REQUIRED.items():
        if key not in a:
            bad(f"missing entry {key!r}")
        if a[key].dtype.kind not in kinds or a[key].ndim != ndim:
            bad(f"entry {key!r} has dtype {a[key].dtype} and {a[key].ndim} dimensions, "
                f"expected kind {kinds!r} and {ndim} dimensions")


def _check_lstm(a: dict[str, np.ndarray], bad) -> tuple[int, int]:
    """P, the LSTM's weights and biases ((4H, d), (4H, H), (4H,)), the normaliser ((d,), rad/s,
    std > 0) and the input transform; returns (d channels, H hidden units)."""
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
    if "input_transform" in a:
        tr = a["input_transform"]
        if tr.dtype.kind != "U" or tr.ndim != 0 or str(tr) not in INPUT_TRANSFORMS:
            bad(f"input_transform must be one of {list(INPUT_TRANSFORMS)}, got {tr!r}")
        if str(tr) == "rate_errors" and d != 6:
            bad(f"input_transform 'rate_errors' needs the 6 channels (3 rates, 3 setpoints), got {d}")
    return d, H


def _check_classes(a: dict[str, np.ndarray], bad) -> int:
    """class_labels and class_names, both (C,) with C >= 1, the labels distinct in 0..n_motors;
    returns C."""
    labels, names = a["class_labels"], a["class_names"]
    C = len(labels)
    n_motors = int(a["n_motors"])
    if C < 1 or names.shape != (C,):
        bad(f"class_labels {labels.shape} and class_names {names.shape} must be (C,) with C >= 1")
    if len(np.unique(labels)) != C or labels.min() < 0 or labels.max() > n_motors:
        bad(f"class_labels must be distinct values in 0..n_motors ({n_motors}), got {labels.tolist()}")
    return C


def _check_forest(a: dict[str, np.ndarray], bad, d: int, H: int, C: int) -> None:
    """The forest's offsets ((T+1,), T >= 1 trees), node arrays ((N,)), leaf values ((L, C), >= 0),
    children (each after its parent in its tree), features (within the H + d + context features of
    ``[h | X_T | context]``), thresholds, and the leaves each tree's offsets count."""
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
    n_ctx = _context_features(a, bad, d)
    if np.any((feat[inner] < 0) | (feat[inner] >= H + d + n_ctx)):
        bad(f"forest_feature must index the {H + d + n_ctx} features [h | X_T | context] at internal nodes")
    if not np.all(np.isfinite(a["forest_threshold"][inner])):
        bad("forest_threshold holds non-finite values at internal nodes")
    leaves_per_tree = np.add.reduceat(leaf.astype(np.int64), no[:-1])
    if not np.array_equal(leaves_per_tree, np.diff(lo)):
        bad("forest_leaf_offsets do not match the leaves (children_left == -1) of each tree")


def _context_features(a: dict[str, np.ndarray], bad, d: int) -> int:
    """The optional flight context's time constants (context_error_tau_s (k,), context_noise_tau_s
    (m,), s > 0; only with the 6 channels); returns its number of features, 3 (k + m)."""
    n_ctx = 0
    for key in ("context_error_tau_s", "context_noise_tau_s"):
        if key in a:
            tau = a[key]
            if tau.dtype.kind != "f" or tau.ndim != 1 or not np.all(np.isfinite(tau)) or np.any(tau <= 0):
                bad(f"{key} must be a 1-D array of time constants > 0 s, got {tau!r}")
            if d != 6:
                bad(f"{key} (a flight context) needs the 6 channels (3 rates, 3 setpoints), got {d}")
            n_ctx += 3 * len(tau)
    return n_ctx


def _check_alarm(a: dict[str, np.ndarray], bad) -> None:
    """The alarm rule (one of :data:`ALARM_RULES`), alarm_k >= 1, alarm_min_probability in [0, 1]
    and the optional alarm_startup_s (a scalar in [0, 60] s)."""
    if str(a["alarm_rule"]) not in ALARM_RULES:
        bad(f"alarm_rule {str(a['alarm_rule'])!r} is not one of {ALARM_RULES}")
    if int(a["alarm_k"]) < 1 or not 0.0 <= float(a["alarm_min_probability"]) <= 1.0:
        bad("alarm_k must be >= 1 and alarm_min_probability in [0, 1]")
    if "alarm_startup_s" in a and not (a["alarm_startup_s"].shape == () and a["alarm_startup_s"].dtype.kind in "fiu"
                                       and 0.0 <= float(a["alarm_startup_s"]) <= 60.0):
        bad(f"alarm_startup_s must be a number of seconds in [0, 60], got {a['alarm_startup_s']!r}")
