"""Export the trained detector to one ``detector.npz`` that :mod:`hexfdi_runtime` runs with numpy only.

The file's layout is documented in :mod:`hexfdi_runtime.detector_file` (format ``hexfdi-lstm-rf``, version 1).
It is a zip of ``.npy`` members, deflate-compressed as ``np.savez_compressed`` writes them, but
written here with fixed member timestamps so that the same model gives the same bytes (DVC sees
an unchanged output), and atomically (a temporary file renamed into place), so a failed export
never leaves a truncated detector behind. Compression: the float32 LSTM weights barely compress
(about 8 %), the forest's arrays (small integers, one-hot leaves) shrink several-fold, and
inflating a few MB at load costs milliseconds.

The LSTM's linear head (the forecast) is not exported: detection uses only the hidden state.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import sklearn
import torch
from sklearn.utils.validation import check_is_fitted

from hexfdi_runtime import FORMAT, FORMAT_VERSION, Detector
from hexfdi_runtime.alarm import alarm_settings
from pipeline import __version__
from pipeline.models.hybrid import LstmForestDetector
from pipeline.prep.windowing import Context, Normalizer
from pipeline.sources.table import SIGNALS

_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def class_names(labels) -> list[str]:
    """0 -> "healthy", i -> "motor_i"."""
    return ["healthy" if int(c) == 0 else f"motor_{int(c)}" for c in labels]


def forest_arrays(forest) -> dict[str, np.ndarray]:
    """A fitted scikit-learn RandomForestClassifier (one output) as flat arrays (see the runtime's layout).

    Leaf values are the trees' class distributions as ``DecisionTreeClassifier.predict_proba``
    returns them: scikit-learn >= 1.4 stores (sample-weighted) fractions in ``tree_.value`` and
    returns them as they are; older versions stored weighted counts and normalised them, which is
    done here when the rows do not already sum to one."""
    if getattr(forest, "n_outputs_", 1) != 1:
        raise ValueError("only single-output forests can be exported")
    n_classes = len(forest.classes_)
    parts = {k: [] for k in ("left", "right", "feature", "threshold", "value", "mean_depth")}
    node_off, leaf_off = [0], [0]
    for est in forest.estimators_:
        tr = est.tree_
        left = tr.children_left.astype(np.int64)
        right = tr.children_right.astype(np.int64)
        leaf = left == -1
        value = np.asarray(tr.value, dtype=np.float64)[:, 0, :n_classes]
        if value.shape[1] != n_classes:
            raise ValueError(f"a tree has {value.shape[1]} classes, the forest {n_classes}")
        lv = value[leaf]
        sums = lv.sum(axis=1, keepdims=True)
        if not np.allclose(sums[sums[:, 0] > 0], 1.0, rtol=0, atol=1e-9):
            lv = lv / np.where(sums == 0, 1.0, sums)
        depth = np.zeros(tr.node_count, np.int64)
        for n in range(tr.node_count):  # children follow their parent in scikit-learn's node order
            if not leaf[n]:
                depth[left[n]] = depth[right[n]] = depth[n] + 1
        w = tr.n_node_samples[leaf].astype(np.float64)
        parts["mean_depth"].append(float((depth[leaf] * w).sum() / w.sum()) if w.sum() > 0 else 0.0)
        parts["left"].append(left.astype(np.int32))
        parts["right"].append(right.astype(np.int32))
        parts["feature"].append(np.where(leaf, -2, tr.feature).astype(np.int32))
        parts["threshold"].append(np.where(leaf, -2.0, tr.threshold).astype(np.float64))
        parts["value"].append(lv)
        node_off.append(node_off[-1] + tr.node_count)
        leaf_off.append(leaf_off[-1] + int(leaf.sum()))
    return {
        "forest_node_offsets": np.asarray(node_off, np.int64),
        "forest_children_left": np.concatenate(parts["left"]),
        "forest_children_right": np.concatenate(parts["right"]),
        "forest_feature": np.concatenate(parts["feature"]),
        "forest_threshold": np.concatenate(parts["threshold"]),
        "forest_leaf_offsets": np.asarray(leaf_off, np.int64),
        "forest_leaf_value": np.ascontiguousarray(np.concatenate(parts["value"])),
        "forest_mean_depth": np.asarray(parts["mean_depth"], np.float64),
    }


def detector_arrays(detector: LstmForestDetector, normalizer: Normalizer, P: int, airframe: str, n_motors: int,
                    alarm: dict | None = None, context: Context | None = None) -> dict[str, np.ndarray]:
    """Every entry of ``detector.npz`` as a plain array (no object arrays); ``context``: the
    flight context the forest was fitted with (None: none)."""
    check_is_fitted(detector, "forest_")
    check_is_fitted(detector.forecaster, "net_")
    net = detector.forecaster.net_
    lstm = net.lstm
    if lstm.num_layers != 1 or lstm.bidirectional or getattr(lstm, "proj_size", 0) or not lstm.batch_first:
        raise ValueError("only a one-layer, unidirectional, batch-first LSTM without projection can be exported")
    sd = {k: v.detach().cpu().numpy() for k, v in lstm.state_dict().items()}
    H, d = lstm.hidden_size, lstm.input_size
    forest = detector.forest_
    ctx = context or Context()
    if forest.n_features_in_ != H + d + ctx.n_features:
        raise ValueError(f"the forest takes {forest.n_features_in_} features, the LSTM and the context give "
                         f"H + d + c = {H} + {d} + {ctx.n_features}")
    mean = np.asarray(normalizer.mean, np.float64)
    std = np.asarray(normalizer.std, np.float64)
    if mean.shape != (d,) or std.shape != (d,):
        raise ValueError(f"normaliser mean/std must be ({d},), got {mean.shape} and {std.shape}")
    labels = np.asarray(forest.classes_)
    if labels.dtype.kind not in "iu":
        raise ValueError(f"class labels must be integers 0..n_motors, got {labels.tolist()}")
    cfg = alarm_settings(alarm)
    producer = (f"hexfdi {__version__}; torch {torch.__version__}; scikit-learn {sklearn.__version__}; "
                f"numpy {np.__version__}")
    arrays = {
        "format": np.array(FORMAT),
        "format_version": np.array(FORMAT_VERSION, np.int64),
        "airframe": np.array(str(airframe)),
        "n_motors": np.array(int(n_motors), np.int64),
        "P": np.array(int(P), np.int64),
        "channels": np.array(SIGNALS[:d] if d == len(SIGNALS) else [f"x{i}" for i in range(d)]),
        "class_labels": labels.astype(np.int64),
        "class_names": np.array(class_names(labels)),
        "input_transform": np.array(str(getattr(normalizer, "inputs", "rates_and_setpoints"))),
        "norm_mean": mean,
        "norm_std": std,
        **({"context_error_tau_s": np.asarray(ctx.error_tau_s, np.float64),
            "context_noise_tau_s": np.asarray(ctx.noise_tau_s, np.float64)} if ctx.n_features else {}),
        "lstm_weight_ih": np.ascontiguousarray(sd["weight_ih_l0"], np.float32),
        "lstm_weight_hh": np.ascontiguousarray(sd["weight_hh_l0"], np.float32),
        "lstm_bias_ih": np.ascontiguousarray(sd["bias_ih_l0"], np.float32),
        "lstm_bias_hh": np.ascontiguousarray(sd["bias_hh_l0"], np.float32),
        **forest_arrays(forest),
        "alarm_rule": np.array(str(cfg["rule"])),
        "alarm_k": np.array(int(cfg["k"]), np.int64),
        "alarm_min_probability": np.array(float(cfg["min_probability"]), np.float64),
        "alarm_startup_s": np.array(float(cfg.get("startup_s", 0.0)), np.float64),
        "producer": np.array(producer),
    }
    for k, v in arrays.items():
        assert v.dtype != object, k
    return arrays


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], compress: bool = True) -> int:
    """Write ``arrays`` as an .npz (what np.savez[_compressed] writes) with fixed member timestamps,
    atomically; returns the file's size in bytes."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
    os.close(fd)
    try:
        method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
        with zipfile.ZipFile(tmp, "w", compression=method, allowZip64=True) as zf:
            for name, arr in arrays.items():
                info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_EPOCH)
                info.compress_type = method
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p.stat().st_size


def export_detector(detector: LstmForestDetector, normalizer: Normalizer, P: int, airframe: str, n_motors: int,
                    path: str | os.PathLike, alarm: dict | None = None, check_windows: np.ndarray | None = None,
                    compress: bool = True, context: Context | None = None,
                    check_context: np.ndarray | None = None) -> dict:
    """Write ``detector.npz`` and return a summary.

    detector: the fitted LSTM + forest; normalizer: the training normaliser (rad/s); P: windows
    are P + 1 steps; airframe, n_motors: the vehicle; alarm: the streaming alarm rule
    (``{"rule": "consecutive", "k": 3, "min_probability": 0.0}`` by default; given keys override).
    check_windows: optional NORMALISED windows (n, P + 1, 6); the written file is then loaded with
    the runtime and compared with ``detector.predict_proba`` on them (summary keys ``parity_*``);
    with a ``context`` (the one the forest was fitted with), ``check_context`` is theirs (n, c).

    Summary: path, bytes (file size), nbytes (uncompressed), n_parameters = n_lstm_parameters +
    n_forest_parameters (:func:`hexfdi_runtime.parameters.detector_parameter_count`, the count
    ``LstmForestDetector.n_parameters`` and ``reports/metrics.json`` give too), n_trees,
    n_tree_nodes, n_leaves, max_depth, hidden_size, flops_per_window, format_version."""
    arrays = detector_arrays(detector, normalizer, P, airframe, n_motors, alarm, context)
    H = arrays["lstm_weight_hh"].shape[1]
    d = arrays["lstm_weight_ih"].shape[1]
    if detector.forecaster.hidden_size != H:
        raise ValueError("forecaster hidden_size does not match its LSTM")
    Detector(arrays, source=str(path))  # validate before anything is written
    size = write_npz(path, arrays, compress=compress)
    det = Detector.load(path)  # and read back what was written
    out = {"path": str(path), "bytes": size, "nbytes": det.nbytes, **det.parameter_counts, "n_trees": det.n_trees, "n_tree_nodes": det.n_tree_nodes,
           "n_leaves": det.n_leaves, "max_depth": int(det.tree_max_depth.max()), "hidden_size": H,
           "n_inputs": d, "flops_per_window": det.flops_per_window(), "format_version": FORMAT_VERSION,
           "compressed": bool(compress)}
    if check_windows is not None and len(check_windows):
        cc = check_context if det.n_context else None
        ref = detector.predict_proba(check_windows, cc)
        got = det.predict_proba(check_windows, normalized=True, context=cc)
        out["parity_windows"] = int(len(ref))
        out["parity_max_abs_proba_diff"] = float(np.abs(ref - got).max())
        out["parity_class_agreement"] = float(np.mean(ref.argmax(1) == got.argmax(1)))
    return out
