"""The alarm rule: ``k`` consecutive windows naming the same motor, each with probability >=
``min_probability``, latch an alarm for that motor; windows ending in the first ``startup_s`` of a
sequence name no motor.

It holds the rule's settings (:data:`DEFAULT_ALARM`, :func:`check_alarm`, :func:`alarm_settings`), the streaming latch
(:class:`AlarmLatch`, one window at a time, giving a :class:`Verdict`) and the same rule over a
whole sequence of window verdicts at once (:func:`alarm_runs`).

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .context import SAMPLE_RATE_HZ

ALARM_RULES = ("consecutive",)
DEFAULT_ALARM = {"rule": "consecutive", "k": 3, "min_probability": 0.0, "startup_s": 0.0}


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


def startup_steps(startup_s: float, rate_hz: float = SAMPLE_RATE_HZ) -> int:
    """The samples (steps) of the alarm rule's start-up hold: ``round(startup_s * rate_hz)``."""
    return int(round(float(startup_s) * rate_hz))


class AlarmLatch:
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


def alarm_runs(cls: np.ndarray, prob: np.ndarray, k: int, min_probability: float,
               first_window: int = 0, steps: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """The alarm rule over a sequence of window verdicts in time order, vectorised.

    cls (n,): each window's class (0 healthy, i motor i); prob (n,): its probability. Returns the
    run (n,) -- windows in a row, ending at each one, naming the same motor with probability >=
    ``min_probability`` (0 where the window names no motor) -- and the index of the first window
    whose run reaches ``k`` (the alarm latches there), or -1. Windows before ``first_window``
    (the alarm's start-up hold) count as naming no motor. ``steps`` (n,), when the windows may
    not be consecutive: the step each one ends at; a window whose step is not the previous
    window's + 1 starts a new run (a gap restarts the stream, as :class:`AlarmLatch` after a
    reset). This is the one vectorised form of the rule: the runtime's scans, the evaluation's
    delays and false alarms, and the soak all count with it."""
    cls = np.asarray(cls, np.int64)
    n = len(cls)
    motor = np.where((cls > 0) & (np.asarray(prob) >= min_probability), cls, 0)
    motor[:max(int(first_window), 0)] = 0
    idx = np.arange(n)
    start = np.ones(n, bool)
    start[1:] = motor[1:] != motor[:-1]
    if steps is not None and n > 1:
        start[1:] |= np.diff(np.asarray(steps, np.int64)) != 1
    run = idx - np.maximum.accumulate(np.where(start, idx, 0)) + 1
    run[motor == 0] = 0
    hit = np.flatnonzero(run >= k)
    return run, int(hit[0]) if hit.size else -1


def check_alarm(alarm: dict) -> dict:
    """A copy of an alarm override (keys of :data:`DEFAULT_ALARM`), checked; ValueError naming the bad key."""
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


def alarm_settings(alarm: dict | None = None) -> dict:
    """The rule's full settings: :data:`DEFAULT_ALARM` under the checked override ``alarm`` (a
    partial or the whole ``alarm`` block of params.yaml); ValueError naming a bad key."""
    return {**DEFAULT_ALARM, **check_alarm(alarm or {})}
