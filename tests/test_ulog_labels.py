"""The label resolution of a ULog (pure): labels.csv row, failure injection, or none."""

from __future__ import annotations

import math

import pytest

from pipeline.sources.ulog import FlightLabels, Injection, LabelProblem, resolve_labels

INJ = Injection(motor=2, onset_s=12.5, severity=0.0)


def _resolve(row=None, inj=None, n_motors=6.0, failure_enabled=1):
    return resolve_labels(row, inj, n_motors, "px4_6001", 13, failure_enabled)


def _unknown(lab: FlightLabels) -> bool:
    return math.isnan(lab.fault_motor) and math.isnan(lab.onset_s) and math.isnan(lab.severity)


def test_a_labels_row_wins_over_the_injection():
    lab = _resolve({"fault_motor": 3, "fault_onset_s": 20.0, "fault_severity": 0.2}, INJ)
    assert (lab.fault_motor, lab.onset_s, lab.severity, lab.restored_s, lab.source) == (3.0, 20.0, 0.2, None,
                                                                                        "labels.csv")
    assert len(lab.notes) == 1 and "labels.csv wins" in lab.notes[0]
    healthy = _resolve({"fault_motor": 0})
    assert healthy.fault_motor == 0.0 and healthy.source == "labels.csv" and healthy.notes == ()
    no_onset = _resolve({"fault_motor": 1}, n_motors=float("nan"))
    assert any("not checked" in n for n in no_onset.notes) and any("labels unknown" in n for n in no_onset.notes)


@pytest.mark.parametrize("row, match", [({"fault_motor": -1}, "must be 0"), ({"fault_motor": 1.5}, "must be 0"),
                                        ({"fault_motor": None}, "must be 0"), ({"fault_motor": 7}, "has 6 motors")])
def test_a_bad_labels_row_is_a_problem(row, match):
    with pytest.raises(LabelProblem, match=match):
        _resolve(row)
    with pytest.raises(LabelProblem, match="more than the label column"):
        _resolve({"fault_motor": 200}, n_motors=float("nan"))


def test_the_injection_labels_the_log():
    lab = _resolve(inj=INJ)
    assert (lab.fault_motor, lab.onset_s, lab.severity, lab.restored_s, lab.source, lab.notes) == (
        2.0, 12.5, 0.0, None, "log", ())
    restored = _resolve(inj=Injection(motor=2, onset_s=12.5, restored_s=15.0))
    assert restored.restored_s == 15.0 and "restored" in restored.notes[0]
    assert _resolve(inj=INJ, failure_enabled=None).source == "log"     # SYS_FAILURE_EN not logged
    with pytest.raises(LabelProblem, match="names motor 200"):
        _resolve(inj=Injection(motor=200, onset_s=1.0), n_motors=float("nan"))


def test_an_injection_for_a_missing_motor_is_ignored():
    lab = _resolve(inj=Injection(motor=8, onset_s=3.0))
    assert _unknown(lab) and lab.source == "none" and "has 6 motors: ignored" in lab.notes[0]


def test_an_injection_px4_does_not_act_on_is_ignored():
    lab = _resolve(inj=INJ, failure_enabled=0)
    assert _unknown(lab) and lab.source == "none" and "SYS_FAILURE_EN is 0" in lab.notes[0]


def test_no_row_and_no_injection_is_unknown():
    lab = _resolve()
    assert _unknown(lab) and lab.source == "none" and lab.restored_s is None and lab.notes == ()
