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
followed by the normalised last step X_T (6) and, when the file has a context, the flight
context c_T (:func:`context_features`: causal exponential averages of the rate tracking error
over the flight so far, and of the rates' step-to-step change, in rad/s); each tree of the forest sends the features to a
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
"""

from __future__ import annotations

import math
from array import array
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = "hexfdi-lstm-rf"
FORMAT_VERSION = 1
ALARM_RULES = ("consecutive",)
DEFAULT_ALARM = {"rule": "consecutive", "k": 3, "min_probability": 0.0, "startup_s": 0.0}

__all__ = ["ALARM_RULES", "DEFAULT_ALARM", "Detector", "DetectorFileError", "FORMAT", "FORMAT_VERSION",
           "Scan", "Verdict", "alarm_runs", "profile_latency", "sliding_windows"]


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


def startup_steps(startup_s: float, rate_hz: float = 1.0 / 0.02) -> int:
    """The samples (steps) of the alarm rule's start-up hold: ``round(startup_s * rate_hz)``."""
    return int(round(float(startup_s) * rate_hz))


class _Alarm:
    """The alarm rule: ``k`` consecutive windows naming the same motor, each with probability
    >= ``min_probability``, latch an alarm for that motor. Windows ending before step ``hold``
    (the start-up: the first ``startup_s`` of the sequence) count as naming no motor."""

    __slots__ = ("k", "min_probability", "hold", "run", "run_motor", "alarm", "alarm_motor", "alarm_step")

    def __init__(self, k: int, min_probability: float, hold: int = 0):
        self.k = k
        self.min_probability = min_probability
        self.hold = hold
        self.reset()

    def reset(self) -> None:
        self.run = 0
        self.run_motor = 0
        self.alarm = False
        self.alarm_motor = 0
        self.alarm_step = -1

    def verdict(self, step: int, cls: int, prob: float) -> Verdict:
        if cls > 0 and prob >= self.min_probability and step >= self.hold:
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


def alarm_runs(cls: np.ndarray, prob: np.ndarray, k: int, min_probability: float,
               first_window: int = 0) -> tuple[np.ndarray, int]:
    """The alarm rule over a sequence of window verdicts, vectorised.

    cls (n,): each window's class (0 healthy, i motor i); prob (n,): its probability. Returns the
    run (n,) -- windows in a row, ending at each one, naming the same motor with probability >=
    ``min_probability`` (0 where the window names no motor) -- and the index of the first window
    whose run reaches ``k`` (the alarm latches there), or -1. Windows before ``first_window``
    (the alarm's start-up hold) count as naming no motor."""
    cls = np.asarray(cls, np.int64)
    n = len(cls)
    motor = np.where((cls > 0) & (np.asarray(prob) >= min_probability), cls, 0)
    motor[:max(int(first_window), 0)] = 0
    idx = np.arange(n)
    start = np.ones(n, bool)
    start[1:] = motor[1:] != motor[:-1]
    run = idx - np.maximum.accumulate(np.where(start, idx, 0)) + 1
    run[motor == 0] = 0
    hit = np.flatnonzero(run >= k)
    return run, int(hit[0]) if hit.size else -1


@dataclass
class Scan:
    """The verdicts on a recorded sequence of ``n_samples`` samples, as arrays.

    Window j ends at sample (step) P + j: cls (n - P,), probability (n - P,), run (n - P,) as in
    :class:`Verdict`; alarm_step: the step the alarm latched at (-1 without alarm), alarm_motor:
    the motor it named (0 without alarm)."""

    P: int
    n_samples: int
    cls: np.ndarray
    probability: np.ndarray
    run: np.ndarray
    alarm_step: int
    alarm_motor: int

    @property
    def alarm(self) -> bool:
        return self.alarm_step >= 0

    def verdicts(self) -> list[Verdict]:
        """One :class:`Verdict` per sample, as :meth:`Detector.update` returns them."""
        a_step, a_motor = self.alarm_step, self.alarm_motor
        out = []
        for s in range(min(self.P, self.n_samples)):
            on = 0 <= a_step <= s
            out.append(Verdict(s, True, -1, 0.0, 0, 0, on, a_motor if on else 0, a_step if on else -1,
                               s - a_step if on else -1))
        for j, (c, p, r) in enumerate(zip(self.cls.tolist(), self.probability.tolist(), self.run.tolist())):
            s = self.P + j
            on = 0 <= a_step <= s
            out.append(Verdict(s, False, c, p, c if c > 0 else 0, r, on, a_motor if on else 0, a_step if on else -1,
                               s - a_step if on else -1))
        return out


_MAX_SOURCE_DEPTH = 90     # CPython's tokenizer allows 100 indentation levels
_SMALL_BATCH = 16          # up to this many windows, the batch forest runs the generated Python


def _compile_forest(feat: list, thr: list, left: list, right: list, offsets: list, leaf_row: list,
                    leaf_value: list, n_classes: int, max_depth: int):
    """A Python function ``forest(f) -> [C floats]``: the sum over trees of the leaf's class values
    for one feature list f (H + d floats).

    Each tree becomes nested ``if x<i> <= threshold:`` blocks in generated source (``x<i>`` a local
    holding ``f[i]``): plain Python
    comparisons on a list run the forest several times faster than walking node arrays. Only
    integers and floats (``repr`` round-trips exactly) are written into the source, never text
    from the file. Trees deeper than the tokenizer's indentation limit are walked as nested tuples
    instead. Either way the sum runs tree by tree in tree order over the non-zero values, which
    gives exactly the floats of the batch path (``x + 0.0 == x``)."""
    if max_depth >= _MAX_SOURCE_DEPTH:
        return _tuple_forest(feat, thr, left, right, offsets, leaf_row, leaf_value, n_classes)
    acc = [f"a{c}" for c in range(n_classes)]
    used = sorted({feat[n] for n in range(len(feat)) if left[n] != -1})
    lines = ["def forest(f):", "    " + " = ".join(acc) + " = 0.0"]
    if used:  # the features the trees compare, as local names (faster than indexing f each time)
        lines.append("    " + ", ".join(f"x{i}" for i in used) + ", = " + ", ".join(f"f[{i}]" for i in used) + ",")
    for t in range(len(offsets) - 1):
        o = offsets[t]
        todo = [("node", 0, 1)]                                # pre-order: if, left subtree, else, right
        while todo:
            kind, j, ind = todo.pop()
            pad = "    " * ind
            if kind == "else":
                lines.append(pad + "else:")
                continue
            n = o + j
            if left[n] == -1:
                adds = [f"a{c} += {v!r}" for c, v in enumerate(leaf_value[leaf_row[n]]) if v != 0.0]
                lines.append(pad + ("; ".join(adds) if adds else "pass"))
            else:
                lines.append(f"{pad}if x{feat[n]} <= {thr[n]!r}:")
                todo += [("node", right[n], ind + 1), ("else", 0, ind), ("node", left[n], ind + 1)]
    lines.append("    return [" + ", ".join(acc) + "]")
    namespace: dict = {}
    exec(compile("\n".join(lines), "<hexfdi forest>", "exec"), {"__builtins__": {}}, namespace)
    return namespace["forest"]


def _tuple_forest(feat: list, thr: list, left: list, right: list, offsets: list, leaf_row: list,
                  leaf_value: list, n_classes: int):
    """The same function as :func:`_compile_forest` by walking nested tuples: an internal node is
    (feature, threshold, left, right), a leaf (-1, 0.0, ((class column, value), ...), None)."""
    roots = []
    for t in range(len(offsets) - 1):
        o = offsets[t]
        nodes: list = [None] * (offsets[t + 1] - o)
        for j in range(len(nodes) - 1, -1, -1):                # children follow their parents
            n = o + j
            if left[n] == -1:
                nodes[j] = (-1, 0.0, tuple((k, v) for k, v in enumerate(leaf_value[leaf_row[n]]) if v != 0.0), None)
            else:
                nodes[j] = (feat[n], thr[n], nodes[left[n]], nodes[right[n]])
        roots.append(nodes[0])

    def forest(f):
        acc = [0.0] * n_classes
        for node in roots:
            fi, th, le, ri = node
            while fi >= 0:
                fi, th, le, ri = le if f[fi] <= th else ri
            for c, v in le:
                acc[c] += v
        return acc
    return forest


def _tree_leaves(tree: tuple, flat: np.ndarray, base: np.ndarray, node: np.ndarray) -> np.ndarray:
    """Leaf rows (into forest_leaf_value) that one tree sends each window to, level by level.

    tree: (child, feature, threshold, leaf_row) in the breadth-first layout of :class:`Detector`
    (siblings adjacent, a leaf points to itself with threshold +inf); flat: the features of all
    windows, flattened; base (m,): where each window's features start in flat; node (m,): scratch.
    All windows descend one level per step (``child = left + (x > threshold)``); every 4 levels the
    ones that reached a leaf drop out, so the work follows the mean leaf depth. Few numpy calls
    per level: the walk for batches of up to a few thousand windows (:func:`_tree_leaves_split`
    for more)."""
    child, feat, thr, leaf_row = tree
    node.fill(0)
    rows, cur = np.arange(len(base), dtype=np.intp), node[:]
    level = 0
    while rows.size:
        x = flat[base + feat[cur]]
        cur = child[cur] + (x > thr[cur])
        level += 1
        if level % 4 == 0 or level >= len(child):
            node[rows] = cur
            keep = thr[cur] != np.inf
            rows, base, cur = rows[keep], base[keep], cur[keep]
    return leaf_row[node]


def _tree_leaves_split(tree: tuple, FT: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """Leaf rows of one tree for the windows ``rows`` (sorted), node by node: ``out[rows]`` is set.

    tree: (child, feature, threshold, leaf_row) as Python lists (the layout of
    :func:`_tree_leaves`); FT (H + d + c, n): the features transposed, one contiguous row per feature.
    Each internal node splits the (sorted) windows that reached it into its two children with one
    gather and two ``np.compress`` (about 3 ns a window each), so a window costs its path's length
    and no per-level index arithmetic; the per-node overhead (a few microseconds, some 250 nodes a
    tree) is why this walk is for tens of thousands of windows and :func:`_tree_leaves` for fewer."""
    child, feat, thr, leaf_row = tree
    take, compress, inf = np.take, np.compress, math.inf
    stack = [(0, rows)]
    pop, push = stack.pop, stack.append
    while stack:
        node, ix = pop()
        t = thr[node]
        if t == inf:
            out[ix] = leaf_row[node]
            continue
        right = take(FT[feat[node]], ix) > t
        c = child[node]
        left = compress(~right, ix)
        if left.size:
            push((c, left))
        if left.size < ix.size:
            push((c + 1, compress(right, ix)))


_SPLIT_WALK_MIN = 16384     # from this many windows a tree is walked node by node (_tree_leaves_split)


# ------------------------------------------------------------------------------- flight context
SAMPLE_DT_S = 0.02          # the 50 Hz grid of every flight table and stream
_EMA_BLOCK = 32             # samples per block of the vectorised exponential average (fastest here)
CONTEXT_AXES = ("roll", "pitch", "yaw")


def ema_coefficient(tau_s: float, dt_s: float = SAMPLE_DT_S) -> float:
    """a of the causal average y_t = y_{t-1} + a (x_t - y_{t-1}) with time constant tau_s (s):
    a = 1 - exp(-dt / tau)."""
    return 1.0 - math.exp(-dt_s / tau_s)


def _ema(x: np.ndarray, a: float) -> np.ndarray:
    """Causal exponential average along the rows of x (k, n) float64 (one channel per row) from a
    zero state: y_t = y_{t-1} + a (x_t - y_{t-1}), y_{-1} = 0; returns (k, n). Vectorised in
    blocks of B samples: inside a block y = M x + r^(j+1) y_carry with M[j, i] = a r^(j-i)
    (i <= j), r = 1 - a, all blocks in one matrix product; the carries from block to block,
    c_b = r^B c_{b-1} + (block b-1's end from zero), by a doubling scan (log2(n / B) steps)."""
    k, n = x.shape
    B = _EMA_BLOCK
    r = 1.0 - a
    j = np.arange(B)
    lag = j[None, :] - j[:, None]                  # MT[i, j] = M[j, i]
    MT = np.where(lag >= 0, a * r ** np.maximum(lag, 0), 0.0)
    nb = -(-n // B)
    if nb * B != n:
        x = np.concatenate([x, np.zeros((k, nb * B - n))], axis=1)
    y = (x.reshape(k * nb, B) @ MT).reshape(k, nb, B)   # y[c, b, j]: block b from a zero state
    end = y[:, :, B - 1].copy()                    # (k, nb): block ends from zero -> true ends
    f, shift = r ** B, 1
    while shift < nb and f > 1e-300:
        end[:, shift:] += f * end[:, :-shift].copy()
        f, shift = f * f, 2 * shift
    carry = np.zeros((k, nb))                      # the true average just before each block
    carry[:, 1:] = end[:, :-1]
    y += carry[:, :, None] * (r ** (j + 1))
    return y.reshape(k, nb * B)[:, :n]


def context_features(signals: np.ndarray, error_tau_s=(), noise_tau_s=(), dt_s: float = SAMPLE_DT_S) -> np.ndarray:
    """The flight context after each sample of a flight, (n, 3 (k + m)) float64, rad/s.

    signals: (n, 6) raw samples [roll, pitch, yaw rate, their setpoints] (rad/s) on the 50 Hz
    grid, the flight from its first scored (airborne) sample. For each tau in ``error_tau_s``
    (k values, s): the causal exponential average of the tracking error rate - setpoint, three
    axes; for each tau in ``noise_tau_s`` (m values): the noise level sqrt(average of the squared
    step-to-step change of the rates), three axes (the first sample's change is 0). Every
    average starts from zero at the first sample. A failed motor leaves an error the controller
    cannot remove; a window of P + 1 steps (80 ms) sees only the start of it, the averages carry
    it for seconds. Row t depends on samples 0..t only, so streaming gives the same values."""
    x = np.asarray(signals, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 6:
        raise ValueError(f"context needs (n, 6) samples of rates and setpoints, got {x.shape}")
    xt = np.ascontiguousarray(x.T)                  # channel-major (6, n)
    cols = []
    if len(error_tau_s):
        err = xt[:3] - xt[3:]
        cols += [_ema(err, ema_coefficient(float(tau), dt_s)) for tau in error_tau_s]
    if len(noise_tau_s):
        step2 = np.zeros((3, len(x)))
        step2[:, 1:] = np.diff(xt[:3], axis=1) ** 2
        cols += [np.sqrt(_ema(step2, ema_coefficient(float(tau), dt_s))) for tau in noise_tau_s]
    return np.vstack(cols).T if cols else np.zeros((len(x), 0))


def _compile_context(error_a: list, noise_a: list):
    """``step(r0, r1, r2, s0, s1, s2, st) -> features``: one sample's update of the streaming
    context state ``st`` (a list: the error averages, the averaged squared rate changes, the
    previous rates and a has-previous flag) and the context (list of floats rounded to float32,
    rad/s), as :func:`context_features`. Generated as straight-line Python from the coefficients
    (floats, repr round-trips exactly) so a sample costs about two microseconds, not a loop."""
    k, m = len(error_a), len(noise_a)
    lines = ["def step(r0, r1, r2, s0, s1, s2, st):", "    e0 = r0 - s0", "    e1 = r1 - s1", "    e2 = r2 - s2"]
    out = []
    for j, a in enumerate(error_a):
        lines += [f"    v{j} = st[{j}]", f"    v{j} += {float(a)!r} * (e{j % 3} - v{j})", f"    st[{j}] = v{j}"]
        out.append(f"v{j}")
    if m:
        p = k + m                                   # st[p:p+3] previous rates, st[p+3] has-previous
        lines += [f"    if st[{p + 3}]:",
                  f"        d0 = r0 - st[{p}]", f"        d1 = r1 - st[{p + 1}]", f"        d2 = r2 - st[{p + 2}]",
                  "        d0 *= d0", "        d1 *= d1", "        d2 *= d2",
                  "    else:", "        d0 = d1 = d2 = 0.0"]
        for j, a in enumerate(noise_a):
            q = k + j
            lines += [f"    v{q} = st[{q}]", f"    v{q} += {float(a)!r} * (d{j % 3} - v{q})", f"    st[{q}] = v{q}"]
            out.append(f"sqrt(v{q})")
        lines.append(f"    st[{p}:{p + 4}] = (r0, r1, r2, 1.0)")
    lines.append("    return f32('f', (" + ", ".join(out) + (",))" if len(out) == 1 else "))") + ".tolist()")
    env = {"sqrt": math.sqrt, "f32": array}
    exec(compile("\n".join(lines) + "\n", "<hexfdi-context>", "exec"), env)
    return env["step"]


def context_names(error_tau_s=(), noise_tau_s=()) -> list[str]:
    """Names of the context columns, in order (e.g. ``roll_error_ema_0.5s``, ``yaw_noise_1s``)."""
    return ([f"{ax}_error_ema_{float(t):g}s" for t in error_tau_s for ax in CONTEXT_AXES]
            + [f"{ax}_noise_{float(t):g}s" for t in noise_tau_s for ax in CONTEXT_AXES])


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


INPUT_TRANSFORMS = ("rates_and_setpoints", "rate_errors")   # as pipeline.windowing.INPUTS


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
    if "input_transform" in a:
        tr = a["input_transform"]
        if tr.dtype.kind != "U" or tr.ndim != 0 or str(tr) not in INPUT_TRANSFORMS:
            bad(f"input_transform must be one of {list(INPUT_TRANSFORMS)}, got {tr!r}")
        if str(tr) == "rate_errors" and d != 6:
            bad(f"input_transform 'rate_errors' needs the 6 channels (3 rates, 3 setpoints), got {d}")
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
    n_ctx = 0
    for key in ("context_error_tau_s", "context_noise_tau_s"):
        if key in a:
            tau = a[key]
            if tau.dtype.kind != "f" or tau.ndim != 1 or not np.all(np.isfinite(tau)) or np.any(tau <= 0):
                bad(f"{key} must be a 1-D array of time constants > 0 s, got {tau!r}")
            if d != 6:
                bad(f"{key} (a flight context) needs the 6 channels (3 rates, 3 setpoints), got {d}")
            n_ctx += 3 * len(tau)
    if np.any((feat[inner] < 0) | (feat[inner] >= H + d + n_ctx)):
        bad(f"forest_feature must index the {H + d + n_ctx} features [h | X_T | context] at internal nodes")
    if not np.all(np.isfinite(a["forest_threshold"][inner])):
        bad("forest_threshold holds non-finite values at internal nodes")
    leaves_per_tree = np.add.reduceat(leaf.astype(np.int64), no[:-1])
    if not np.array_equal(leaves_per_tree, np.diff(lo)):
        bad("forest_leaf_offsets do not match the leaves (children_left == -1) of each tree")
    if str(a["alarm_rule"]) not in ALARM_RULES:
        bad(f"alarm_rule {str(a['alarm_rule'])!r} is not one of {ALARM_RULES}")
    if int(a["alarm_k"]) < 1 or not 0.0 <= float(a["alarm_min_probability"]) <= 1.0:
        bad("alarm_k must be >= 1 and alarm_min_probability in [0, 1]")
    if "alarm_startup_s" in a and not (a["alarm_startup_s"].shape == () and a["alarm_startup_s"].dtype.kind in "fiu"
                                       and 0.0 <= float(a["alarm_startup_s"]) <= 60.0):
        bad(f"alarm_startup_s must be a number of seconds in [0, 60], got {a['alarm_startup_s']!r}")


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
    if "startup_s" in out and not 0.0 <= float(out["startup_s"]) <= 60.0:
        raise ValueError(f"alarm.startup_s must be in [0, 60] s, got {out['startup_s']!r}")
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
               "min_probability": float(a["alarm_min_probability"]),
               "startup_s": float(a["alarm_startup_s"]) if "alarm_startup_s" in a else 0.0}
        if alarm:
            cfg.update(_check_alarm(alarm))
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
        self._Wih = np.ascontiguousarray(wih)          # (4H, d)   input projection, samples as columns
        self._Whh = np.ascontiguousarray(whh)          # (4H, H)   recurrence, windows as columns
        self._bias = np.ascontiguousarray(bias)        # (4H,)

        # ---- forest for batches: each tree renumbered breadth-first so that the children of a node
        # are adjacent (right = left + 1), a leaf points to itself with threshold +inf; one level of
        # the walk is then child = left[node] + (x > threshold[node]) for every window at once.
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
        leaf_row = np.cumsum(is_leaf) - 1                          # node -> its row in forest_leaf_value
        thr32 = _round_down_f32(np.where(is_leaf, 0.0, thr))
        self._leaf_value = np.ascontiguousarray(a["forest_leaf_value"], dtype=np.float64)
        self._leaf_value_T = np.ascontiguousarray(self._leaf_value.T)     # (C, leaves), for _forest_settle
        # early settling needs every leaf to add at most 1 to a class (scikit-learn's are fractions)
        self._votes_bounded = bool(np.all(self._leaf_value <= 1.0 + 1e-12))
        self._trees = []
        max_depth, mean_depth = [], []
        for t in range(T):
            o = int(no[t])
            order = [0]                                             # breadth-first, tree-local old ids
            for old in order:                                       # (the list grows while it is read)
                if left[o + old] != -1:
                    order += [int(left[o + old]), int(right[o + old])]
            order = np.asarray(order, np.int64)
            new_id = np.empty(len(order), np.int64)
            new_id[order] = np.arange(len(order))
            g = o + order                                           # global old id of each new node
            leaf = is_leaf[g]
            child = np.where(leaf, np.arange(len(order)), new_id[np.where(leaf, 0, left[g])])
            self._trees.append((child.astype(np.intp), np.where(leaf, 0, feat[g]).astype(np.intp),
                                np.where(leaf, np.float32(np.inf), thr32[g]).astype(np.float32),
                                np.where(leaf, leaf_row[g], -1).astype(np.intp)))
        depth = np.zeros(self.n_tree_nodes, np.int64)
        g_left = np.where(is_leaf, 0, left + np.repeat(no[:-1], np.diff(no)))
        g_right = np.where(is_leaf, 0, right + np.repeat(no[:-1], np.diff(no)))
        level, frontier = 0, no[:-1][~is_leaf[no[:-1]]]
        while frontier.size:                                         # one level of all trees at a time
            level += 1
            children = np.concatenate([g_left[frontier], g_right[frontier]])
            depth[children] = level
            frontier = children[~is_leaf[children]]
        self._tree_lists = None                       # the trees as Python lists, for _tree_leaves_split
        self.tree_max_depth = np.maximum.reduceat(depth, no[:-1]).astype(np.int64)
        self.tree_mean_depth = (a["forest_mean_depth"].astype(np.float64) if "forest_mean_depth" in a
                                and a["forest_mean_depth"].shape == (T,) else None)

        # ---- forest for one window: Python source generated from the arrays (nested ifs, one
        # block per tree adding its leaf's non-zero class values, in tree order), compiled once.
        # Only integers and floats (repr round-trips exactly) are written into it, never text read
        # from the file, so loading still executes nothing that the file holds.
        self._forest_src = (feat.tolist(), thr.tolist(), left.tolist(), right.tolist(), no.tolist(),
                            leaf_row.tolist(), self._leaf_value.tolist(), self.n_classes,
                            int(self.tree_max_depth.max()))
        self._forest_fn = None
        if streaming:
            self._forest_one  # compile now (about 0.2 s), not at the first streamed sample

        self._init_stream()

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(cls, path: str | os.PathLike, alarm: dict | None = None, streaming: bool = True) -> "Detector":
        """Load ``detector.npz``; ``alarm`` overrides the file's alarm rule (keys k, min_probability).
        ``streaming=False`` (batch scoring) defers compiling the one-window forest until it is used.

        Raises FileNotFoundError for a missing file and :class:`DetectorFileError` (a ValueError)
        naming the file and the problem for a corrupt, truncated, foreign or wrong-version file."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such detector file")
        arrays = _read_npz(p)
        self = cls(arrays, source=str(p), alarm=alarm, streaming=streaming)
        self.file_bytes = p.stat().st_size
        return self

    @property
    def _forest_one(self):
        """The one-window forest (:func:`_compile_forest`), compiled on first use."""
        if self._forest_fn is None:
            self._forest_fn = _compile_forest(*self._forest_src)
        return self._forest_fn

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

    def _project(self, X: np.ndarray) -> np.ndarray:
        """Input projection of samples X (m, d) float32, C-contiguous: W_ih X^T + b, (4H, m), one
        sample per column (the one routine for windows and sequences, so both round alike)."""
        out = np.matmul(self._Wih, X.T)
        out += self._bias[:, None]
        return out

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

    def _features_T(self, Xn: np.ndarray, context: np.ndarray | None = None, piece: int = 1024) -> np.ndarray:
        """The forest's input for normalised windows Xn (n, L, d) float32, transposed: (H + d + c, n)
        float32, rows h_{P+1} (from a zero state), X_T, then the context (n, c) given (float32), one
        window per column."""
        n, L, d = Xn.shape
        H = self.hidden_size
        FT = np.empty((H + d + self.n_context, n), np.float32)
        for i in range(0, n, piece):                        # LSTM in cache-sized pieces
            part = Xn[i:i + piece]
            q = len(part)
            xp = self._project(np.ascontiguousarray(part.transpose(1, 0, 2)).reshape(L * q, d))
            FT[:H, i:i + q] = self._recur([xp[:, t * q:(t + 1) * q] for t in range(L)])
        FT[H:H + d] = Xn[:, -1].T
        if self.n_context:
            FT[H + d:] = context.T
        return FT

    def _recur(self, steps: list[np.ndarray]) -> np.ndarray:
        """Run the LSTM from a zero state over L steps given as their input projections, transposed:
        each (4H, n) float32, one window per column, bias included, gate rows ordered i, f, o, g and
        pre-scaled; returns h_L transposed, (H, n).

        Column-major windows keep every gate a contiguous block of rows, so the element-wise work
        runs on contiguous memory (measured 1.7x faster than windows as rows, whose three sigmoid
        gates are a strided slice)."""
        n, H = steps[0].shape[1], self.hidden_size
        H3 = 3 * H
        G = np.empty((4 * H, n), np.float32)
        tmp = np.empty((H, n), np.float32)
        c = np.empty((H, n), np.float32)
        h = np.empty((H, n), np.float32)
        for t, xp_t in enumerate(steps):
            if t == 0:
                G[...] = xp_t
            else:
                np.matmul(self._Whh, h, out=G)
                G += xp_t
            np.tanh(G, out=G)
            s = G[:H3]
            s *= 0.5
            s += 0.5
            if t == 0:
                np.multiply(G[:H], G[H3:], out=c)                  # c = i g
            else:
                np.multiply(G[H:2 * H], c, out=c)                  # c = f c + i g
                np.multiply(G[:H], G[H3:], out=tmp)
                c += tmp
            np.tanh(c, out=tmp)
            np.multiply(G[2 * H:H3], tmp, out=h)                   # h = o tanh(c)
        return h

    def features(self, windows: np.ndarray, normalized: bool = False, context: np.ndarray | None = None
                 ) -> np.ndarray:
        """[h_{P+1} | X_T | context] (n, H + d + c) float32, the forest's input; windows raw rad/s
        unless ``normalized``; ``context`` as :meth:`predict_proba`."""
        Xn = self._as_windows(windows, normalized)
        return np.ascontiguousarray(self._features_T(Xn, self._check_context(context, len(Xn))).T)

    def _leaf_walk(self, FT: np.ndarray):
        """``leaves(t, rows)``: the leaf rows that tree t sends the windows ``rows`` (sorted column
        indices into the features FT (H + d + c, n) float32) to: node by node
        (:func:`_tree_leaves_split`) for tens of thousands of windows, level by level
        (:func:`_tree_leaves`, on a row-major copy made once) for fewer. Both give the same leaves."""
        nf, n = FT.shape
        rowmajor: list = []                               # [flat features, scratch], made on first use
        out = np.empty(n, np.intp)

        def leaves(t: int, rows: np.ndarray) -> np.ndarray:
            if len(rows) >= _SPLIT_WALK_MIN:
                if self._tree_lists is None:
                    self._tree_lists = [tuple(a.tolist() for a in tree) for tree in self._trees]
                _tree_leaves_split(self._tree_lists[t], FT, rows, out)
                return out if len(rows) == n else out[rows]
            if not rowmajor:
                rowmajor.extend([np.ascontiguousarray(FT.T).ravel(), np.empty(n, np.intp)])
            flat, node = rowmajor
            return _tree_leaves(self._trees[t], flat, rows * nf, node[:len(rows)])

        return leaves

    def _forest_proba(self, FT: np.ndarray, small: bool = True) -> np.ndarray:
        """Mean leaf distribution (n, C) of the features FT (H + d + c, n) float32 (one window a column).

        Tree by tree (:meth:`_leaf_walk`), each window's leaf is found and its class values added;
        leaf values are summed in tree order, as scikit-learn does, then divided by the number of
        trees. Up to ``_SMALL_BATCH`` windows (with ``small``) the generated one-window forest
        does the same sums."""
        n = FT.shape[1]
        if small and n <= _SMALL_BATCH:  # a few windows: the generated Python forest, same sums
            return np.array([self._forest_one(f) for f in FT.T.tolist()], np.float64).reshape(n, self.n_classes) \
                / self.n_trees
        leaves, rows = self._leaf_walk(FT), np.arange(n, dtype=np.intp)
        proba = np.zeros((n, self.n_classes), np.float64)
        for t in range(self.n_trees):
            proba += np.take(self._leaf_value, leaves(t, rows), axis=0)
        proba /= self.n_trees
        return proba

    def _forest_settle(self, FT: np.ndarray, min_probability: float) -> tuple[np.ndarray, np.ndarray]:
        """The forest's class for each window of FT (H + d + c, n), stopping early for the windows
        whose class can no longer change: (column index (n,), probability (n,)).

        A leaf adds at most 1 to a class's vote, so after t of T trees a window whose leading class
        leads the second by more than T - t is settled; it is settled for the alarm rule too when
        its final probability is known to be on one side of ``min_probability`` (votes / T is a
        lower bound, (votes + T - t) / T an upper one). The class is the exact argmax of the full
        forest; the probability is exact for windows that went through all trees and a lower
        bound (on the same side of ``min_probability``) for the others."""
        n = FT.shape[1]
        T, C = self.n_trees, self.n_classes
        leaves = self._leaf_walk(FT)
        k_out, p_out = np.empty(n, np.intp), np.empty(n, np.float64)
        rows = np.arange(n, dtype=np.intp)               # the windows still unsettled
        acc = np.zeros((C, n), np.float64)               # their votes, class-major (contiguous rows)
        top, nxt, scratch = np.empty(n), np.empty(n), np.empty(n)

        def finish(sel: np.ndarray, votes: np.ndarray) -> None:   # votes (C, len(sel)) -> outputs
            k = np.argmax(votes, axis=0)
            k_out[sel] = k
            p_out[sel] = np.take_along_axis(votes, k[None], axis=0)[0] / T

        for t in range(T):
            acc += np.take(self._leaf_value_T, leaves(t, rows), axis=1)
            left = T - t - 1
            if left and C > 1 and self._votes_bounded and 2 * (t + 1) > T:
                m = len(rows)
                a, b, s = top[:m], nxt[:m], scratch[:m]              # the two largest votes
                np.maximum(acc[0], acc[1], out=a)
                np.minimum(acc[0], acc[1], out=b)
                for row in acc[2:]:
                    np.maximum(b, np.minimum(a, row, out=s), out=b)
                    np.maximum(a, row, out=a)
                settled = a - b > left + 1e-9
                if min_probability > 0.0:
                    settled &= (a / T >= min_probability) | ((a + left) / T < min_probability - 1e-12)
                if settled.any():
                    finish(rows[settled], acc[:, settled])
                    keep = ~settled
                    rows, acc = np.compress(keep, rows), np.compress(keep, acc, axis=1)
                    if not rows.size:
                        break
        if rows.size:
            finish(rows, acc)
        return k_out, p_out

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
            out[i:i + chunk] = self._forest_proba(self._features_T(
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

    def _scan_windows(self, signals: np.ndarray, exact_probability: bool, context: np.ndarray | None,
                      chunk: int = 1 << 18) -> tuple[np.ndarray, np.ndarray]:
        """(column index, probability) of every window of a raw sequence (n, d), n >= P + 1;
        ``context``: the sequence's :meth:`context` rows (n, c), None without one.

        Each sample is normalised and projected through the LSTM's input weights once (a window's
        step t is the projection of sample j + t, a view); then blocks of ``chunk`` windows run
        the recurrence and the forest (all trees, or :meth:`_forest_settle`)."""
        L, H, P, d = self.window_length, self.hidden_size, self.P, self.n_inputs
        xn = self.normalize(signals)
        n = len(xn) - P
        k = np.empty(n, np.intp)
        prob = np.empty(n, np.float64)
        for i in range(0, n, chunk):
            m = min(chunk, n - i)
            proj = self._project(xn[i:i + m + P])                  # (4H, m + P): sample j is column j
            FT = np.empty((H + d + self.n_context, m), np.float32)
            for j in range(0, m, 1024):                            # LSTM in cache-sized pieces
                q = min(1024, m - j)
                FT[:H, j:j + q] = self._recur([proj[:, j + t:j + t + q] for t in range(L)])
            FT[H:H + d] = xn[i + P:i + P + m].T
            if self.n_context:
                FT[H + d:] = context[i + P:i + P + m].T
            if exact_probability:
                pr = self._forest_proba(FT)
                kk = np.argmax(pr, axis=1)
                k[i:i + m], prob[i:i + m] = kk, pr[np.arange(m), kk]
            else:
                k[i:i + m], prob[i:i + m] = self._forest_settle(FT, self.alarm_config["min_probability"])
        return k, prob

    def scan_arrays(self, signals: np.ndarray, exact_probability: bool = True, workers: int = 1) -> "Scan":
        """Classify every window of a recorded sequence (n, 6) of raw samples in batch and apply the
        alarm rule, vectorised: the verdicts a fresh stream of :meth:`update` calls would give, as
        arrays (see :class:`Scan`). The streaming state is untouched.

        ``exact_probability=False`` lets the forest stop early for windows whose class is settled
        (:meth:`_forest_settle`): the classes, runs and the alarm are the same, ``probability`` is
        then a lower bound for those windows (the alarm window's is recomputed exactly).
        ``workers`` > 1 splits a long sequence between that many forked processes (POSIX only;
        elsewhere, or for short sequences, one process)."""
        signals = np.asarray(signals)
        if signals.ndim != 2 or signals.shape[1] != self.n_inputs:
            raise ValueError(f"signals must be (n, {self.n_inputs}) samples of {self.channels}, got {signals.shape}")
        if not np.all(np.isfinite(signals)):
            raise ValueError("signals hold non-finite values (NaN or inf)")
        n = len(signals) - self.P
        ctx = self.context(signals) if self.n_context and n > 0 else None   # the whole flight, once
        if n <= 0:
            k, prob = np.zeros(0, np.intp), np.zeros(0)
        elif workers > 1 and n >= 2 * _MIN_WINDOWS_PER_WORKER and _can_fork():
            k, prob = _scan_forked(self, signals, exact_probability, workers, ctx)
        else:
            k, prob = self._scan_windows(signals, exact_probability, ctx)
        cls = self.classes_[k]
        run, alarm_j = alarm_runs(cls, prob, self.alarm_config["k"], self.alarm_config["min_probability"],
                                  first_window=self.startup_steps - self.P)
        if alarm_j >= 0 and not exact_probability:  # the alarm window's exact probability
            FT = self._features_T(self.normalize(signals[alarm_j:alarm_j + self.window_length][None]),
                                  None if ctx is None else ctx[self.P + alarm_j][None])
            prob = prob.copy()
            prob[alarm_j] = self._forest_proba(FT, small=False)[0, k[alarm_j]]
        alarm_step = -1 if alarm_j < 0 else self.P + alarm_j
        return Scan(P=self.P, n_samples=len(signals), cls=cls, probability=prob, run=run, alarm_step=alarm_step,
                    alarm_motor=int(cls[alarm_j]) if alarm_j >= 0 else 0)

    def scan(self, signals: np.ndarray) -> list[Verdict]:
        """Verdicts for a recorded sequence (n, 6) of raw samples, as a fresh stream of :meth:`update`
        calls would give them (computed by :meth:`scan_arrays`; the streaming state is untouched)."""
        return self.scan_arrays(signals).verdicts()

    # ------------------------------------------------------------------ streaming
    def _init_stream(self) -> None:
        """Buffers for :meth:`update`, allocated once.

        Streaming keeps the LSTM chains in flight: the chain started j samples ago has seen j
        samples. The P + 1 chains live in the columns of a ring, [c; h; x; 1] (2H + d + 1, P + 1),
        whose rows [h; x; 1] are ``_aug``: each sample zeroes the oldest column's c and h (a new
        chain from the zero state, one write), writes the normalised sample into every column's x
        rows, and advances all
        chains with one product, [W_hh | W_ih | b] (4H, H + d + 1) @ ``_aug``, whose gates are
        contiguous blocks of rows. The chain then in the column after the new one has seen P + 1
        samples: its h is the window's h_{P+1} -- the numbers of running the window from a zero
        state. Every buffer is contiguous and nothing shifts (measured 3x faster than four
        per-gate products on shifted row-major states)."""
        H, P, d = self.hidden_size, self.P, self.n_inputs
        L = P + 1
        self._mean_list, self._std_list = self._mean.tolist(), self._std.tolist()
        self._W_aug = np.ascontiguousarray(np.hstack([self._Whh, self._Wih, self._bias[:, None]]))
        ring = self._ring = np.zeros((2 * H + d + 1, L), np.float32)   # [c; h; x; 1], contiguous rows
        self._c, self._h, self._hc = ring[:H], ring[H:2 * H], ring[:2 * H]
        self._aug = ring[H:]                                # [h; x; 1]: what the product reads
        self._x_rows = ring[2 * H:2 * H + d]
        self._x_rows_T = self._x_rows.T                     # (L, d): one sample broadcast to every chain
        G = self._G = np.zeros((4 * H, L), np.float32)
        self._tmp = np.empty((H, L), np.float32)
        self._g_views = (G[:3 * H], G[:H], G[H:2 * H], G[2 * H:3 * H], G[3 * H:])
        self._labels = self.classes_.tolist()
        self._class_range = range(self.n_classes)
        # flight context: one coefficient per context column (three axes per time constant)
        self._ctx_step = _compile_context([ema_coefficient(t) for t in self.context_error_tau_s for _ in CONTEXT_AXES],
                                          [ema_coefficient(t) for t in self.context_noise_tau_s for _ in CONTEXT_AXES])
        self._ctx_state_len = self.n_context + (4 if self.context_noise_tau_s else 0)
        self._alarm = _Alarm(self.alarm_config["k"], self.alarm_config["min_probability"], self.startup_steps)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (samples, chains, alarm): call between flights."""
        self._ring.fill(0.0)
        self._ring[-1] = 1.0
        self._proba = [0.0] * self.n_classes
        self._step = -1
        self._alarm.reset()
        self._ctx_state = [0.0] * self._ctx_state_len         # see _compile_context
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
        L = self.window_length
        slot = self._step % L
        h, c, G, tmp = self._h, self._c, self._G, self._tmp
        self._hc[:, slot] = 0.0                            # a new chain in the oldest column
        self._x_rows_T[...] = x                            # rounded to float32, into every chain
        np.matmul(self._W_aug, self._aug, out=G)           # all chains, all gates, input and bias
        np.tanh(G, out=G)
        g_sig, g_i, g_f, g_o, g_g = self._g_views
        np.multiply(g_sig, 0.5, out=g_sig)
        np.add(g_sig, 0.5, out=g_sig)
        np.multiply(g_f, c, out=c)                         # c = f c + i g
        np.multiply(g_i, g_g, out=tmp)
        np.add(c, tmp, out=c)
        np.tanh(c, out=tmp)
        np.multiply(g_o, tmp, out=h)                       # h = o tanh(c)
        step = self._step
        if step < self.P:
            return self._alarm.warming(step)
        # forest on [h_{P+1} | X_T]: sum the leaves' class values in tree order, then / T
        f = h[:, (slot + 1) % L].tolist()                 # the chain that has seen P + 1 samples
        f.extend(self._x_rows[:, slot].tolist())
        if self.n_context:                                 # rounded to float32 as the batch features
            f.extend(self._ctx)
        T = self.n_trees
        p = self._proba = [v / T for v in self._forest_one(f)]
        k = max(self._class_range, key=p.__getitem__)
        return self._alarm.verdict(step, self._labels[k], p[k])


# ------------------------------------------------------------------------------ forked workers
_MIN_WINDOWS_PER_WORKER = 20000
_FORK_JOB: tuple | None = None        # (detector, signals, exact) for the forked children to read


def _can_fork() -> bool:
    import multiprocessing

    return hasattr(os, "fork") and "fork" in multiprocessing.get_all_start_methods()


def _scan_part(bounds: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    det, signals, exact, ctx = _FORK_JOB
    a, b = bounds
    return det._scan_windows(signals[a:b + det.P], exact, None if ctx is None else ctx[a:b + det.P])


def _scan_forked(det: "Detector", signals: np.ndarray, exact: bool, workers: int,
                 context: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Detector._scan_windows` over contiguous parts of the windows in forked processes
    (each part gets its P samples of overlap; the children inherit detector, samples and the
    flight context, computed once over the whole sequence)."""
    import multiprocessing

    global _FORK_JOB
    n = len(signals) - det.P
    workers = max(1, min(int(workers), n // _MIN_WINDOWS_PER_WORKER))
    cuts = np.linspace(0, n, workers + 1).astype(int)
    _FORK_JOB = (det, signals, exact, context)
    try:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            parts = pool.map(_scan_part, list(zip(cuts[:-1], cuts[1:])))
    finally:
        _FORK_JOB = None
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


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
    C = det.context(samples)[det.P:det.P + len(W)] if det.n_context else None
    W = np.ascontiguousarray(np.resize(W, (batch_size,) + W.shape[1:]))
    if C is not None:
        C = np.ascontiguousarray(np.resize(C, (batch_size, det.n_context)))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        det.predict_proba(W, context=C)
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
