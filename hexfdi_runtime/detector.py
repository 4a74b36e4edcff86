"""The detector as it runs on the vehicle: :class:`Detector`, loaded from ``detector.npz``
(:mod:`~hexfdi_runtime.detector_file`), composing the LSTM (:mod:`~hexfdi_runtime.lstm`), the
forest (:mod:`~hexfdi_runtime.forest`), the flight context (:mod:`~hexfdi_runtime.context`) and the
alarm rule (:mod:`~hexfdi_runtime.alarm`); whole recorded flights go through
:mod:`~hexfdi_runtime.scan`.

It classifies windows of P + 1 consecutive 50 Hz steps of the six signals
``[roll_rate, pitch_rate, yaw_rate, roll_rate_sp, pitch_rate_sp, yaw_rate_sp]`` (rad/s), either in
batches (:meth:`Detector.predict_proba`) or one sample at a time (:meth:`Detector.update`), and
reproduces the training-side ``LstmForestDetector.predict_proba`` (torch + scikit-learn) to
float32 rounding.

The model (REFERENCE.md section 1): a window is normalised per channel (x - mean) / std, run
through one LSTM layer from a zero state; the features are the final hidden state h_{P+1} (H)
followed by the normalised last step X_T (6) and, when the file has a context, the flight
context c_T (:func:`~hexfdi_runtime.context.context_features`: causal exponential averages of the
rate tracking error over the flight so far, and of the rates' step-to-step change, in rad/s);
each tree of the forest sends the features to a leaf (left when ``feature <= threshold``)
holding a class distribution, and the forest's probability is the mean of its trees' leaf
distributions.

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np

from .alarm import AlarmLatch, Verdict, check_alarm, startup_steps
from .context import CONTEXT_AXES, compile_context, context_features, context_names, ema_coefficient
from .detector_file import check_arrays, read_npz
from .forest import Forest
from .lstm import Lstm, LstmStream
from .parameters import detector_parameter_count
from .scan import Scan, scan_arrays


class Detector:
    """The exported LSTM + forest detector (numpy only). Build with :meth:`load`.

    Batch: :meth:`predict_proba` / :meth:`predict` on raw windows (n, P + 1, 6) in rad/s (with
    their flight context, ``context=``, when the file has one: :attr:`n_context` > 0).
    Streaming: :meth:`update` with one 50 Hz sample (6,) at a time, :meth:`reset` between flights;
    :meth:`scan` / :meth:`scan_arrays` give the same verdicts for a whole recorded flight at batch
    speed (the context computed over it).

    Arithmetic: the LSTM runs in float32 (as the float32 torch reference), normalisation in float64
    then rounded to float32 (as ``Normalizer.transform``), the forest compares the float32 features
    exactly with its float64 thresholds and averages its trees' leaf distributions in float64.
    """

    def __init__(self, arrays: dict[str, np.ndarray], source: str = "<arrays>", alarm: dict | None = None,
                 streaming: bool = True):
        arrays = {str(k): np.asarray(v) for k, v in arrays.items()}
        check_arrays(arrays, source)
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
               "min_probability": float(a["alarm_min_probability"]),
               "startup_s": float(a["alarm_startup_s"]) if "alarm_startup_s" in a else 0.0}
        if alarm:
            cfg.update(check_alarm(alarm))
        self.alarm_config = {"rule": cfg["rule"], "k": int(cfg["k"]), "min_probability": float(cfg["min_probability"]),
                             "startup_s": float(cfg["startup_s"])}
        self.startup_steps = startup_steps(self.alarm_config["startup_s"])   # the alarm's start-up hold, samples

        # ---- inputs and normaliser (float64, as Normalizer.transform)
        self.input_transform = str(a["input_transform"]) if "input_transform" in a else "rates_and_setpoints"
        self._rate_errors = self.input_transform == "rate_errors"
        self._mean = a["norm_mean"].astype(np.float64)
        self._std = a["norm_std"].astype(np.float64)

        # ---- flight context (optional): causal averages over the flight, after X_T in the features
        self.context_error_tau_s = tuple(a["context_error_tau_s"].tolist()) if "context_error_tau_s" in a else ()
        self.context_noise_tau_s = tuple(a["context_noise_tau_s"].tolist()) if "context_noise_tau_s" in a else ()
        self.context_columns = context_names(self.context_error_tau_s, self.context_noise_tau_s)
        self.n_context = len(self.context_columns)

        # ---- LSTM (float32 kernels) and forest
        self.lstm = Lstm(a["lstm_weight_ih"], a["lstm_weight_hh"], a["lstm_bias_ih"], a["lstm_bias_hh"])
        self.hidden_size = self.lstm.hidden_size
        self.forest = f = Forest(a, self.n_classes)
        self.n_trees, self.n_tree_nodes, self.n_leaves = f.n_trees, f.n_tree_nodes, f.n_leaves
        self.tree_max_depth, self.tree_mean_depth = f.tree_max_depth, f.tree_mean_depth
        if streaming:
            f.one  # compile the one-window forest now (about 0.2 s), not at the first streamed sample

        self._init_stream()

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(cls, path: str | os.PathLike, alarm: dict | None = None, streaming: bool = True) -> "Detector":
        """Load ``detector.npz``; ``alarm`` overrides the file's alarm rule (keys k, min_probability).
        ``streaming=False`` (batch scoring) defers compiling the one-window forest until it is used.

        Raises FileNotFoundError for a missing file and :class:`DetectorFileError` (a ValueError)
        naming the file and the problem for a corrupt, truncated, foreign or wrong-version file."""
        p = Path(path)
        if p.is_dir():
            raise FileNotFoundError(f"{p}: a folder, not a detector file")
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such detector file")
        arrays = read_npz(p)
        self = cls(arrays, source=str(p), alarm=alarm, streaming=streaming)
        self.file_bytes = p.stat().st_size
        return self

    # ------------------------------------------------------------------ sizes and cost
    @property
    def parameter_counts(self) -> dict[str, int]:
        """``n_lstm_parameters``, ``n_forest_parameters`` and their sum ``n_parameters``, as
        :func:`~hexfdi_runtime.parameters.detector_parameter_count` defines them (the one
        definition the training side uses too)."""
        return detector_parameter_count(self.n_inputs, self.hidden_size, self.n_tree_nodes, self.n_leaves,
                                        self.n_classes)

    @property
    def n_lstm_parameters(self) -> int:
        """4H d + 4H H + 8H (weight_ih, weight_hh, bias_ih, bias_hh)."""
        return self.parameter_counts["n_lstm_parameters"]

    @property
    def n_forest_parameters(self) -> int:
        """2 per internal node (feature, threshold) + C per leaf (its class distribution)."""
        return self.parameter_counts["n_forest_parameters"]

    @property
    def n_parameters(self) -> int:
        """LSTM parameters + forest parameters (see :attr:`n_lstm_parameters`, :attr:`n_forest_parameters`)."""
        return self.parameter_counts["n_parameters"]

    @property
    def norm_mean(self) -> np.ndarray:
        """Per-channel mean of the training flights (n_inputs,) float64, rad/s, in the order of
        :attr:`channels` (a copy; the normaliser computes (x - mean) / std)."""
        return self._mean.copy()

    @property
    def norm_std(self) -> np.ndarray:
        """Per-channel standard deviation of the training flights (n_inputs,) float64, rad/s, in
        the order of :attr:`channels` (a copy)."""
        return self._std.copy()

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
                "n_motors": self.n_motors, "P": self.P, "input_transform": self.input_transform,
                "context_error_tau_s": list(self.context_error_tau_s),
                "context_noise_tau_s": list(self.context_noise_tau_s),
                "hidden_size": self.hidden_size, "n_trees": self.n_trees, "n_tree_nodes": self.n_tree_nodes, "n_leaves": self.n_leaves,
                "max_depth": int(self.tree_max_depth.max()), "classes": self.classes_.tolist(),
                "n_parameters": self.n_parameters, "n_lstm_parameters": self.n_lstm_parameters,
                "nbytes": self.nbytes, "file_bytes": self.file_bytes,
                "flops_per_window": self.flops_per_window(), "alarm": dict(self.alarm_config)}

    def __repr__(self) -> str:
        return (f"Detector({self.source!r}, H={self.hidden_size}, P={self.P}, trees={self.n_trees}, "
                f"nodes={self.n_tree_nodes}, classes={self.classes_.tolist()})")

    # ------------------------------------------------------------------ batch inference
    def _inputs(self, raw: np.ndarray) -> np.ndarray:
        """The model's channels (float64 copy) of raw samples (..., d): with ``rate_errors``
        channels 3..5 become rate - setpoint."""
        x = np.array(raw, dtype=np.float64)
        if self._rate_errors:
            x[..., 3:] = x[..., :3] - x[..., 3:]
        return x

    def normalize(self, windows_raw: np.ndarray) -> np.ndarray:
        """The model's channels, (x - mean) / std each, float64 then float32 (as ``Normalizer.transform``)."""
        return ((self._inputs(windows_raw) - self._mean) / self._std).astype(np.float32)

    def _as_windows(self, windows: np.ndarray, normalized: bool) -> np.ndarray:
        X = np.asarray(windows)
        L, d = self.window_length, self.n_inputs
        if X.ndim != 3 or X.shape[1:] != (L, d):
            raise ValueError(f"windows must be (n, {L}, {d}) (P + 1 = {L} steps of {self.channels}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("windows hold non-finite values (NaN or inf)")
        return np.asarray(X, dtype=np.float32) if normalized else self.normalize(X)

    def context(self, signals: np.ndarray) -> np.ndarray:
        """This detector's flight context (n, c) float32 after each raw sample of a flight (n, 6)
        (:func:`context_features` with the file's time constants; (n, 0) without a context)."""
        return context_features(signals, self.context_error_tau_s, self.context_noise_tau_s).astype(np.float32)

    def _check_context(self, context, n: int) -> np.ndarray | None:
        if not self.n_context:
            return None
        if context is None:
            raise ValueError(f"{self.source}: this detector reads each window's flight context "
                             f"({', '.join(self.context_columns[::3])}...); pass context= (n, {self.n_context}) "
                             "rows of Detector.context(flight samples) at each window's last sample, or score "
                             "whole flights with scan_arrays / update")
        c = np.asarray(context, dtype=np.float32)
        if c.shape != (n, self.n_context):
            raise ValueError(f"context must be ({n}, {self.n_context}) {self.context_columns}, got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("context holds non-finite values (NaN or inf)")
        return c

    def features_T(self, Xn: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """The forest's input for normalised windows Xn (n, L, d) float32, transposed: (H + d + c, n)
        float32, rows h_{P+1} (from a zero state), X_T, then the context (n, c) given (float32), one
        window per column."""
        n, L, d = Xn.shape
        H = self.hidden_size
        FT = np.empty((H + d + self.n_context, n), np.float32)
        self.lstm.final_hidden(Xn, FT[:H])
        FT[H:H + d] = Xn[:, -1].T
        if self.n_context:
            FT[H + d:] = context.T
        return FT

    def features(self, windows: np.ndarray, normalized: bool = False, context: np.ndarray | None = None
                 ) -> np.ndarray:
        """[h_{P+1} | X_T | context] (n, H + d + c) float32, the forest's input; windows raw rad/s
        unless ``normalized``; ``context`` as :meth:`predict_proba`."""
        Xn = self._as_windows(windows, normalized)
        return np.ascontiguousarray(self.features_T(Xn, self._check_context(context, len(Xn))).T)

    def predict_proba(self, windows: np.ndarray, normalized: bool = False, chunk: int = 8192,
                      threads: int | None = None, context: np.ndarray | None = None) -> np.ndarray:
        """Class probabilities (n, C), columns :attr:`classes_`, of windows (n, P + 1, 6).

        Windows are raw rates in rad/s in the order of :attr:`channels`, normalised here; pass
        ``normalized=True`` for windows already normalised with this detector's normaliser.
        A detector with a flight context (:attr:`n_context` > 0) needs ``context``: (n, c), the
        rows of :meth:`context` of each window's flight at the window's last sample (a window
        alone does not hold its flight's past).
        Blocks of ``chunk`` windows are classified independently, on ``threads`` threads (numpy
        releases the GIL in its loops; default: the machine's CPUs, at most 4, and one thread
        for a single block). Every block does the same arithmetic whatever the thread count, so
        the result does not depend on it."""
        Xn = self._as_windows(windows, normalized)
        n = len(Xn)
        ctx = self._check_context(context, n)
        out = np.empty((n, self.n_classes), np.float64)
        starts = range(0, n, chunk)

        def block(i: int) -> None:
            out[i:i + chunk] = self.forest.proba(self.features_T(
                Xn[i:i + chunk], None if ctx is None else ctx[i:i + chunk]))

        if threads is None:
            threads = min(os.cpu_count() or 1, 4)
        threads = max(1, min(int(threads), len(starts)))
        if threads == 1:
            for i in starts:
                block(i)
        else:
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(block, starts))
        return out

    def predict(self, windows: np.ndarray, normalized: bool = False, context: np.ndarray | None = None
                ) -> np.ndarray:
        """Class of each window (n,): 0 healthy, i motor i (``context`` as :meth:`predict_proba`)."""
        return self.classes_[np.argmax(self.predict_proba(windows, normalized, context=context), axis=1)]

    def scan_arrays(self, signals: np.ndarray, exact_probability: bool = True, workers: int = 1) -> Scan:
        """Every window of a recorded sequence (n, 6) of raw samples classified in batch, the alarm
        rule applied: the verdicts a fresh stream of :meth:`update` calls would give, as arrays
        (:func:`hexfdi_runtime.scan.scan_arrays`: ``exact_probability=False`` lets the forest stop
        early for settled windows, ``workers`` > 1 forks processes for a long sequence). The
        streaming state is untouched."""
        return scan_arrays(self, signals, exact_probability, workers)

    def scan(self, signals: np.ndarray) -> list[Verdict]:
        """Verdicts for a recorded sequence (n, 6) of raw samples, as a fresh stream of :meth:`update`
        calls would give them (computed by :meth:`scan_arrays`; the streaming state is untouched)."""
        return self.scan_arrays(signals).verdicts()

    # ------------------------------------------------------------------ streaming
    def _init_stream(self) -> None:
        """State for :meth:`update`, allocated once: the LSTM chains in flight
        (:class:`~hexfdi_runtime.lstm.LstmStream`), the flight context's running averages and the
        alarm latch."""
        self._mean_list, self._std_list = self._mean.tolist(), self._std.tolist()
        self._lstm_stream = LstmStream(self.lstm, self.window_length)
        self._labels = self.classes_.tolist()
        self._class_range = range(self.n_classes)
        # flight context: one coefficient per context column (three axes per time constant)
        self._ctx_step = compile_context([ema_coefficient(t) for t in self.context_error_tau_s for _ in CONTEXT_AXES],
                                         [ema_coefficient(t) for t in self.context_noise_tau_s for _ in CONTEXT_AXES])
        self._ctx_state_len = self.n_context + (4 if self.context_noise_tau_s else 0)
        self._alarm = AlarmLatch(self.alarm_config["k"], self.alarm_config["min_probability"], self.startup_steps)
        self.reset()

    def new_stream(self) -> "Detector":
        """Another detector on the same file with a stream of its own (LSTM chains, flight context,
        alarm latch), as a fresh :meth:`load` would give, sharing this one's read-only weights and
        compiled forest: one load for many flights streamed side by side."""
        other = copy.copy(self)
        other._init_stream()
        return other

    def reset(self) -> None:
        """Forget the stream (samples, chains, alarm): call between flights."""
        self._lstm_stream.reset()
        self._proba = [0.0] * self.n_classes
        self._step = -1
        self._alarm.reset()
        self._ctx_state = [0.0] * self._ctx_state_len         # see compile_context
        self._ctx = []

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
        raw = sample
        if self._rate_errors:
            r0, r1, r2, s0, s1, s2 = sample
            sample = (r0, r1, r2, r0 - s0, r1 - s1, r2 - s2)
        x = [(v - m) / s for v, m, s in zip(sample, self._mean_list, self._std_list)]
        if not math.isfinite(sum(x)):
            raise ValueError(f"sample {list(sample)} holds non-finite values")
        self._step += 1
        if self.n_context:
            self._ctx = self._ctx_step(*raw, self._ctx_state)
        step = self._step
        slot = step % self.window_length
        self._lstm_stream.push(x, slot)
        if step < self.P:
            return self._alarm.warming(step)
        # forest on [h_{P+1} | X_T | c]: sum the leaves' class values in tree order, then / T
        f = self._lstm_stream.window_features(slot)
        if self.n_context:                                 # rounded to float32 as the batch features
            f.extend(self._ctx)
        T = self.n_trees
        p = self._proba = [v / T for v in self.forest.one(f)]
        k = max(self._class_range, key=p.__getitem__)
        return self._alarm.verdict(step, self._labels[k], p[k])

