"""Metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.evaluation.metrics import (
    balanced_accuracy,
    classification_metrics,
    confusion_matrix,
    detection_delays,
    false_alarms,
    per_class_accuracy,
)


def test_confusion_and_balanced_accuracy_by_hand():
    y = np.array([0, 0, 0, 0, 1, 1, 2, 2])
    p = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    cm = confusion_matrix(y, p, 3)
    assert cm.tolist() == [[3, 1, 0], [0, 1, 1], [0, 0, 2]]
    assert per_class_accuracy(cm) == [0.75, 0.5, 1.0]
    assert balanced_accuracy(cm) == pytest.approx((0.75 + 0.5 + 1.0) / 3)
    assert per_class_accuracy(confusion_matrix(y, p, 4))[3] is None  # absent class is not averaged
    assert balanced_accuracy(confusion_matrix(y, p, 4)) == pytest.approx(0.75)


def test_detection_delay_counts_steps_from_onset_to_first_right_window():
    # flight a: onset at step 10, wrong motor at 10-11, right from 13 -> delay 3
    steps = np.arange(5, 20)
    ya = np.where(steps >= 10, 4, 0)
    pa = np.where(steps >= 13, 4, np.where(steps >= 10, 2, 0))
    # flight b: never detected
    yb = np.where(steps >= 8, 1, 0)
    pb = np.zeros_like(yb)
    y = np.concatenate([ya, yb]); p = np.concatenate([pa, pb])
    fl = np.array(["a"] * 15 + ["b"] * 15); st = np.concatenate([steps, steps])
    d = {x["flight_id"]: x for x in detection_delays(y, p, fl, st)}
    assert d["a"]["delay_steps"] == 3 and d["a"]["motor"] == 4 and d["a"]["onset_step"] == 10
    assert d["b"]["delay_steps"] is None
    m = classification_metrics(y, p, fl, st, 7)
    assert m["detection_delay_steps_median"] == 3
    assert m["detection_delay_steps_per_motor"]["4"]["median"] == 3
    assert m["missed_flights"] == 1 and m["faulty_flights"] == 2


def test_false_alarms_count_misclassified_healthy_runs_per_healthy_hour():
    # 180000 healthy windows = 1 hour at 50 Hz; two runs called faulty -> 2 runs per hour
    n = 180000
    y = np.zeros(n, int)
    p = np.zeros(n, int)
    p[100:110] = 3  # one event of 10 windows
    p[5000] = 1  # a second event
    fa = false_alarms(y, p, np.array(["h"] * n), np.arange(n))
    assert fa["false_alarm_events"] == 2
    assert fa["misclassified_healthy_runs_per_hour"] == pytest.approx(2.0) and "false_alarms_per_hour" not in fa
    # pre-onset parts of faulty flights count as healthy time; post-onset predictions do not alarm
    y2 = np.array([0, 0, 0, 5, 5]); p2 = np.array([0, 2, 0, 5, 5])
    fa2 = false_alarms(y2, p2, np.array(["f"] * 5), np.arange(5))
    assert fa2["false_alarm_events"] == 1 and fa2["healthy_hours"] == pytest.approx(3 / 50 / 3600)


def test_alarm_rule_latches_after_k_consecutive_same_motor():
    from pipeline.evaluation.metrics import alarm_rule_metrics, latch_alarm

    st = np.arange(10)
    pred = np.array([0, 2, 2, 3, 3, 3, 3, 0, 0, 0])
    p = np.ones(10)
    assert latch_alarm(pred, p, st, 3) == (5, 3)
    assert latch_alarm(pred, p, st, 5) == (None, 0)
    assert latch_alarm(pred, np.full(10, 0.4), st, 3, min_probability=0.5) == (None, 0)
    # a gap in steps restarts the run
    assert latch_alarm(np.array([3, 3, 3]), np.ones(3), np.array([0, 1, 5]), 3) == (None, 0)
    # flight f: onset at step 4 (motor 3), alarm latches at step 5 -> delay 1; flight h: healthy with
    # an early 3-run -> one false alarm
    y = np.concatenate([np.where(st >= 4, 3, 0), np.zeros(10, int)])
    pr = np.concatenate([pred, np.array([0, 1, 1, 1, 0, 0, 0, 0, 0, 0])])
    m = alarm_rule_metrics(y, pr, np.ones(20), np.repeat(["f", "h"], 10), np.tile(st, 2), k=3)
    assert m["detection_delay_steps_median"] == 1 and m["detection_delay_ms_median"] == 20.0
    assert m["false_alarm_flights"] == 1 and m["correct_flights"] == 1
    assert m["healthy_hours"] == pytest.approx(14 / 50 / 3600)


def test_alarm_rule_matches_the_runtime_stream():
    """The evaluation's latch and the numpy runtime's streaming latch agree on random sequences."""
    from hexfdi_runtime.alarm import AlarmLatch
    from pipeline.evaluation.metrics import latch_alarm

    rng = np.random.default_rng(0)
    for _ in range(200):
        n = 30
        pred = rng.choice([0, 0, 1, 2], n)
        prob = rng.uniform(0.3, 1.0, n)
        a = AlarmLatch(3, 0.5)
        stream = [a.verdict(i, int(c), float(q)) for i, (c, q) in enumerate(zip(pred, prob))]
        i, motor = latch_alarm(pred, prob, np.arange(n), 3, 0.5)
        latched = [v for v in stream if v.alarm]
        assert (i is None) == (not latched)
        if latched:
            assert latched[0].alarm_step == i and latched[0].alarm_motor == motor


def test_alarm_rule_over_gaps_and_the_hold_is_a_stream_restarted_at_each_gap():
    """The evaluation's latch (the runtime's alarm_runs given the steps) equals the runtime's
    streaming latch restarted at every gap in the windows' steps, with the start-up hold by step."""
    from hexfdi_runtime.alarm import AlarmLatch
    from pipeline.evaluation.metrics import latch_alarm

    rng = np.random.default_rng(1)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        step = np.cumsum(rng.choice([1, 1, 1, 1, 2, 5], n)) + int(rng.integers(0, 5))
        pred = rng.choice([0, 1, 1, 2], n)
        prob = rng.uniform(0.3, 1.0, n)
        k, min_p, hold = int(rng.integers(1, 4)), float(rng.choice([0.0, 0.6])), int(rng.choice([0, 8]))
        latch, want = AlarmLatch(k, min_p, hold), (None, 0)
        for i, (s, c, p) in enumerate(zip(step.tolist(), pred.tolist(), prob.tolist())):
            if i and s != step[i - 1] + 1:
                latch.reset()                       # a new stream after the gap
            if latch.verdict(s, c, p).alarm:
                want = (i, c)
                break
        assert latch_alarm(pred, prob, step, k, min_p, startup_steps=hold) == want
