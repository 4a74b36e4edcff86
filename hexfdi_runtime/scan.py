"""Scanning a recorded flight: every window of a sequence of raw samples classified at batch
speed and the alarm rule applied (:func:`scan_arrays`, giving a :class:`Scan`: the verdicts a fresh
stream of :meth:`~hexfdi_runtime.detector.Detector.update` calls would give), a long flight split
between forked worker processes; and the sliding windows of a sequence.

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .alarm import Verdict, alarm_runs

if TYPE_CHECKING:
    from .detector import Detector


def sliding_windows(signals: np.ndarray, P: int) -> np.ndarray:
    """All windows (stride 1) of a (n, d) signal sequence: a (n - P, P + 1, d) read-only view."""
    signals = np.asarray(signals)
    if signals.ndim != 2:
        raise ValueError(f"signals must be (n, d), got shape {signals.shape}")
    if len(signals) < P + 1:
        return np.zeros((0, P + 1, signals.shape[1]), dtype=signals.dtype)
    return np.lib.stride_tricks.sliding_window_view(signals, P + 1, axis=0).transpose(0, 2, 1)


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
        """One :class:`Verdict` per sample, as ``Detector.update`` returns them."""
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


def scan_windows(det: "Detector", signals: np.ndarray, exact_probability: bool, context: np.ndarray | None,
                 chunk: int = 1 << 18) -> tuple[np.ndarray, np.ndarray]:
    """(column index, probability) of every window of a raw sequence (n, d), n >= P + 1;
    ``context``: the sequence's :meth:`~hexfdi_runtime.detector.Detector.context` rows (n, c),
    None without one.

    Each sample is normalised and projected through the LSTM's input weights once (a window's
    step t is the projection of sample j + t, a view); then blocks of ``chunk`` windows run
    the recurrence and the forest (all trees, or :meth:`~hexfdi_runtime.forest.Forest.settle`)."""
    L, H, P, d = det.window_length, det.hidden_size, det.P, det.n_inputs
    lstm, forest = det.lstm, det.forest
    xn = det.normalize(signals)
    n = len(xn) - P
    k = np.empty(n, np.intp)
    prob = np.empty(n, np.float64)
    for i in range(0, n, chunk):
        m = min(chunk, n - i)
        proj = lstm.project(xn[i:i + m + P])                   # (4H, m + P): sample j is column j
        FT = np.empty((H + d + det.n_context, m), np.float32)
        for j in range(0, m, 1024):                            # LSTM in cache-sized pieces
            q = min(1024, m - j)
            FT[:H, j:j + q] = lstm.recur([proj[:, j + t:j + t + q] for t in range(L)])
        FT[H:H + d] = xn[i + P:i + P + m].T
        if det.n_context:
            FT[H + d:] = context[i + P:i + P + m].T
        if exact_probability:
            pr = forest.proba(FT)
            kk = np.argmax(pr, axis=1)
            k[i:i + m], prob[i:i + m] = kk, pr[np.arange(m), kk]
        else:
            k[i:i + m], prob[i:i + m] = forest.settle(FT, det.alarm_config["min_probability"])
    return k, prob


def scan_arrays(det: "Detector", signals: np.ndarray, exact_probability: bool = True, workers: int = 1) -> Scan:
    """Classify every window of a recorded sequence (n, 6) of raw samples in batch and apply the
    alarm rule, vectorised: the verdicts a fresh stream of ``det.update`` calls would give, as
    arrays (see :class:`Scan`). The detector's streaming state is untouched.

    ``exact_probability=False`` lets the forest stop early for windows whose class is settled
    (:meth:`~hexfdi_runtime.forest.Forest.settle`): the classes, runs and the alarm are the same,
    ``probability`` is then a lower bound for those windows (the alarm window's is recomputed
    exactly). ``workers`` > 1 splits a long sequence between that many forked processes (POSIX
    only; elsewhere, or for short sequences, one process)."""
    signals = np.asarray(signals)
    if signals.ndim != 2 or signals.shape[1] != det.n_inputs:
        raise ValueError(f"signals must be (n, {det.n_inputs}) samples of {det.channels}, got {signals.shape}")
    if not np.all(np.isfinite(signals)):
        raise ValueError("signals hold non-finite values (NaN or inf)")
    P = det.P
    n = len(signals) - P
    ctx = det.context(signals) if det.n_context and n > 0 else None   # the whole flight, once
    if n <= 0:
        k, prob = np.zeros(0, np.intp), np.zeros(0)
    elif workers > 1 and n >= 2 * _MIN_WINDOWS_PER_WORKER and _can_fork():
        k, prob = _scan_forked(det, signals, exact_probability, workers, ctx)
    else:
        k, prob = scan_windows(det, signals, exact_probability, ctx)
    cls = det.classes_[k]
    run, alarm_j = alarm_runs(cls, prob, det.alarm_config["k"], det.alarm_config["min_probability"],
                              first_window=det.startup_steps - P)
    if alarm_j >= 0 and not exact_probability:  # the alarm window's exact probability
        FT = det.features_T(det.normalize(signals[alarm_j:alarm_j + det.window_length][None]),
                            None if ctx is None else ctx[P + alarm_j][None])
        prob = prob.copy()
        prob[alarm_j] = det.forest.proba(FT, small=False)[0, k[alarm_j]]
    alarm_step = -1 if alarm_j < 0 else P + alarm_j
    return Scan(P=P, n_samples=len(signals), cls=cls, probability=prob, run=run, alarm_step=alarm_step,
                alarm_motor=int(cls[alarm_j]) if alarm_j >= 0 else 0)


# ------------------------------------------------------------------------------ forked workers
_MIN_WINDOWS_PER_WORKER = 20000
_FORK_JOB: tuple | None = None        # (detector, signals, exact, context) for the forked children


def _can_fork() -> bool:
    import multiprocessing

    return hasattr(os, "fork") and "fork" in multiprocessing.get_all_start_methods()


def _scan_part(bounds: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    det, signals, exact, ctx = _FORK_JOB
    a, b = bounds
    return scan_windows(det, signals[a:b + det.P], exact, None if ctx is None else ctx[a:b + det.P])


def _scan_forked(det: "Detector", signals: np.ndarray, exact: bool, workers: int,
                 context: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scan_windows` over contiguous parts of the windows in forked processes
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
