"""Tests of the Great Expectations validation suite (pipeline/prep/validation.py).

Small synthetic tables: three hexa flights of 150 rows (3 s) at 50 Hz: two healthy and one where
motor 3 fails at 2.0 s. Each broken case injects one fault into one flight and checks that just
that flight fails, for the right expectation. GE costs ~1.5 s per call whatever the size, so the
cases share one call (each on its own copy of the flights) through module-scoped fixtures.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from pipeline.common.errors import HexfdiError, ParamError
from pipeline.prep.validation import ValidationConfig, ValidationResult, check_failed_fraction, validate_flights
from pipeline.sources.table import SIGNALS, as_table

N = 150
RATE = 50.0
HEALTHY, FAULTY, OTHER = "sim-1-0", "sim-1-1", "sim-1-2"
IDS = [HEALTHY, FAULTY, OTHER]
ONSET = 2.0


def _flight(fid: str, motor: int = 0, onset: float = ONSET, n: int = N, rate: float = RATE, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    data = {"flight_id": fid, "t": t}
    for c in SIGNALS:
        data[c] = rng.normal(0.0, 0.3, n)
    lab = np.zeros(n, dtype=np.int8)
    if motor:
        lab[t >= onset - 1e-9] = motor
    data["label"] = lab
    return pd.DataFrame(data)


def _meta_row(fid: str, motor=0, onset=np.nan, n_motors=6):
    return {"flight_id": fid, "source": "sim", "airframe": "typhoon_h480", "n_motors": n_motors,
            "fault_motor": motor, "fault_onset_s": onset, "fault_severity": 0.0 if motor else np.nan,
            "split": "train", "file": f"{fid}.csv"}


def clean() -> tuple[pd.DataFrame, pd.DataFrame]:
    """Three flights: healthy, motor 3 failing at 2.0 s, healthy."""
    frames = [_flight(HEALTHY, seed=1), _flight(FAULTY, motor=3, seed=2), _flight(OTHER, seed=3)]
    meta = pd.DataFrame([_meta_row(HEALTHY), _meta_row(FAULTY, 3, ONSET), _meta_row(OTHER)])
    return as_table(pd.concat(frames, ignore_index=True)), meta


def _rows(table: pd.DataFrame, fid: str) -> np.ndarray:
    return np.flatnonzero((table["flight_id"] == fid).to_numpy())


def _replace_flight(table: pd.DataFrame, fid: str, new: pd.DataFrame) -> pd.DataFrame:
    keep = table[table["flight_id"] != fid]
    return as_table(pd.concat([keep, new], ignore_index=True))


# Each injector takes the clean (table, meta) and returns a broken copy.

def inject_nan(table, meta):
    table = table.copy()
    table.loc[_rows(table, HEALTHY)[40], "roll_rate"] = np.nan
    return table, meta


def inject_duplicate_t(table, meta):
    f = table[table["flight_id"] == FAULTY].reset_index(drop=True)
    f = pd.concat([f.iloc[:51], f.iloc[50:51], f.iloc[51:]], ignore_index=True)  # row 50 logged twice
    return _replace_flight(table, FAULTY, f), meta


def inject_backwards_t(table, meta):
    table = table.copy()
    r = _rows(table, HEALTHY)
    t = table["t"].to_numpy(copy=True)
    t[r[60]], t[r[61]] = t[r[61]], t[r[60]]
    table["t"] = t
    return table, meta


def inject_25hz(table, meta):
    return _replace_flight(table, OTHER, _flight(OTHER, rate=25.0, seed=3)), meta


def inject_label_9(table, meta):
    table = table.copy()
    r = _rows(table, HEALTHY)
    table.loc[r[120:], "label"] = 9  # "motor 9 failed" on a hexa
    return table, meta


def inject_back_to_0(table, meta):
    table = table.copy()
    table.loc[_rows(table, FAULTY)[130:], "label"] = 0
    return table, meta


def inject_rate_limit(table, meta):
    table = table.copy()
    table.loc[_rows(table, OTHER)[70], "pitch_rate_sp"] = 40.0  # rad/s, beyond 35
    return table, meta


def inject_short(table, meta):
    return _replace_flight(table, HEALTHY, _flight(HEALTHY, n=80, seed=1)), meta  # 1.58 s


CASES = {
    # name: (injector, flight it breaks, expectations that must be named, others allowed)
    "nan_rate": (inject_nan, HEALTHY, {"not_null:roll_rate"}, set()),
    "duplicate_t": (inject_duplicate_t, FAULTY, {"t_increasing"}, {"t_step"}),
    "backwards_t": (inject_backwards_t, HEALTHY, {"t_increasing"}, {"t_step"}),
    "25hz": (inject_25hz, OTHER, {"t_step"}, set()),
    "label_9_on_hexa": (inject_label_9, HEALTHY, {"label_values", "label_n_motors"}, {"label_fault_motor"}),
    "label_back_to_0": (inject_back_to_0, FAULTY, {"label_sequence"}, set()),
    "rate_beyond_limit": (inject_rate_limit, OTHER, {"range:pitch_rate_sp"}, set()),
    "too_short": (inject_short, HEALTHY, {"flight_duration"}, set()),
}


@pytest.fixture(scope="module")
def cfg() -> ValidationConfig:
    return ValidationConfig()


@pytest.fixture(scope="module")
def clean_result(cfg) -> ValidationResult:
    table, meta = clean()
    return validate_flights(table, meta, cfg)


@pytest.fixture(scope="module")
def broken_result(cfg) -> ValidationResult:
    """All cases in one GE call (GE's fixed cost is per call): each case is its own copy of the
    three clean flights, ids prefixed "<case>/", with its fault injected into one of them."""
    tables, metas = [], []
    for name, (inject, *_rest) in CASES.items():
        table, meta = inject(*clean())
        tables.append(table.assign(flight_id=name + "/" + table["flight_id"].astype(str)))
        metas.append(meta.assign(flight_id=name + "/" + meta["flight_id"].astype(str)))
    return validate_flights(as_table(pd.concat(tables, ignore_index=True)), pd.concat(metas, ignore_index=True), cfg)


def _case(res: ValidationResult, case: str) -> tuple[dict[str, list[dict]], list[str]]:
    """The case's failures and valid ids, with its id prefix removed."""
    pre = case + "/"
    failed = {k[len(pre):]: v for k, v in res.failed.items() if k.startswith(pre)}
    valid = [k[len(pre):] for k in res.valid_ids if k.startswith(pre)]
    return failed, valid


@pytest.fixture(scope="module")
def missing_column_result(cfg) -> ValidationResult:
    table, meta = clean()
    return validate_flights(table.drop(columns=["yaw_rate"]), meta, cfg)


def _names(result: ValidationResult, fid: str) -> set[str]:
    return {f["expectation"] for f in result.failed.get(fid, [])}


# ----------------------------------------------------------------------------------------- clean

def test_clean_table_passes(clean_result):
    assert clean_result.valid_ids == sorted(IDS)
    assert clean_result.failed == {}
    rep = clean_result.report
    assert (rep["n_flights"], rep["n_valid"], rep["n_failed"], rep["failed_fraction"]) == (3, 3, 0, 0.0)
    assert list(rep["flights"]) == sorted(IDS)
    assert rep["flights"][FAULTY] == {"passed": True, "file": f"{FAULTY}.csv", "failures": []}
    for name in ["table_columns", "dtype:flight_id", "not_null:t", "t_increasing", "t_step", "range:roll_rate",
                 "label_values", "label_n_motors", "label_sequence", "fault_onset", "flight_duration"]:
        assert name in rep["expectations"]
    json.dumps(rep, allow_nan=False)  # strict JSON: no NaN/inf


def test_great_expectations_not_imported_at_module_level():
    code = "import sys, pipeline.prep.validation; print('great_expectations' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ----------------------------------------------------------------------------------------- broken

@pytest.mark.parametrize("case", list(CASES))
def test_injected_fault_breaks_only_its_flight(broken_result, case):
    _inject, fid, required, allowed = CASES[case]
    failed, valid = _case(broken_result, case)
    assert list(failed) == [fid], (case, failed)
    assert valid == sorted(set(IDS) - {fid})
    names = {f["expectation"] for f in failed[fid]}
    assert required <= names <= required | allowed, (case, names)
    assert broken_result.report["flights"][f"{case}/{fid}"]["passed"] is False
    for f in failed[fid]:
        assert set(f) >= {"expectation", "column", "reason", "rows"} and f["reason"]


def test_broken_report_is_strict_json_and_sorted(broken_result):
    rep = broken_result.report
    assert list(rep["flights"]) == sorted(rep["flights"])
    assert rep["n_flights"] == 3 * len(CASES) and rep["n_failed"] == len(CASES)
    assert rep["table_failures"] == []
    json.dumps(rep, allow_nan=False)


def _failure(res: ValidationResult, fid: str, name: str) -> dict:
    return {x["expectation"]: x for x in res.failed[fid]}[name]


def test_failing_rows_are_reported_as_t(broken_result):
    f = _failure(broken_result, f"nan_rate/{HEALTHY}", "not_null:roll_rate")
    assert f["column"] == "roll_rate" and f["n_rows"] == 1
    assert f["rows"] == [pytest.approx(40 / RATE)]  # t of the NaN row, s
    f = _failure(broken_result, f"label_back_to_0/{FAULTY}", "label_sequence")
    assert f["rows"] == [pytest.approx(130 / RATE)] and f["n_rows"] == 1
    f = _failure(broken_result, f"25hz/{OTHER}", "t_step")
    assert f["n_rows"] == N - 1 and len(f["rows"]) == ValidationConfig().max_rows_reported
    f = _failure(broken_result, f"too_short/{HEALTHY}", "flight_duration")
    assert "1.58" in f["reason"]


def test_missing_column_fails_every_flight(missing_column_result):
    res = missing_column_result
    assert res.valid_ids == []
    assert sorted(res.failed) == sorted(IDS)
    for fid in IDS:
        assert "table_columns" in _names(res, fid)
    reason = {f["expectation"]: f for f in res.report["table_failures"]}["table_columns"]["reason"]
    assert "yaw_rate" in reason
    assert res.report["failed_fraction"] == 1.0


def test_other_label_and_meta_rules(cfg):
    """One GE call over several flights, each breaking (or not) one rule of 5 and 6."""
    frames, meta = [], []

    def add(fid, frame, **m):
        frames.append(frame.assign(flight_id=fid))
        meta.append(_meta_row(fid, **m))

    f = _flight("mix", seed=4)
    f.loc[:19, "label"] = -1
    add("mix", f)                                                     # -1 mixed with 0
    add("all_unknown", _flight("u", seed=5).assign(label=np.int8(-1)), motor=3, onset=ONSET)  # fine
    add("late_labels", _flight("l", motor=3, onset=2.5, seed=6), motor=3, onset=ONSET)        # 0.5 s off
    add("no_fault_rows", _flight("n", seed=7), motor=3, onset=ONSET)  # meta says motor 3 at 2 s, labels never
    add("onset_past_end", _flight("p", seed=8), motor=3, onset=10.0)  # fine: the flight ends before the onset
    add("label_7_hexa", _flight("h7", motor=7, seed=9), motor=7, onset=ONSET)                 # 7 > 6 motors
    add("label_7_unknown_n", _flight("u7", motor=7, seed=10), motor=7, onset=ONSET, n_motors=np.nan)  # fine
    add("motor_7_hexa_no_onset", _flight("m7", seed=15).assign(label=np.int8(-1)), motor=7, onset=np.nan)  # 7 > 6
    g = _flight("two", motor=3, seed=11)
    g.loc[120:, "label"] = 4
    add("two_motors", g, motor=3, onset=ONSET)                        # a second motor
    add("wrong_motor", _flight("w", motor=2, seed=12), motor=3, onset=ONSET)                  # labels say 2
    inf = _flight("i", seed=13)
    inf.loc[10, "yaw_rate"] = np.inf
    add("inf_rate", inf)
    frames.append(_flight("no_meta", seed=14))                       # rows without a meta row
    meta.append(_meta_row("no_rows"))                                # a meta row without rows
    table = as_table(pd.concat(frames, ignore_index=True))
    res = validate_flights(table, pd.DataFrame(meta), cfg)

    expected = {
        "mix": {"label_unknown_mix"},
        "late_labels": {"fault_onset"},
        "no_fault_rows": {"fault_onset"},
        "label_7_hexa": {"label_n_motors", "flight_motor"},
        "motor_7_hexa_no_onset": {"flight_motor"},                    # unknown rows, but no such motor
        "two_motors": {"label_sequence", "label_fault_motor"},
        "wrong_motor": {"label_fault_motor"},
        "inf_rate": {"range:yaw_rate"},
        "no_meta": {"flight_meta"},
        "no_rows": {"flight_rows"},
    }
    assert {fid: _names(res, fid) for fid in res.failed} == expected
    assert res.valid_ids == ["all_unknown", "label_7_unknown_n", "onset_past_end"]
    onset = {f["expectation"]: f for f in res.failed["late_labels"]}["fault_onset"]
    assert onset["rows"] == [pytest.approx(2.5)]
    assert res.report["n_flights"] == 13 and res.report["flights"]["no_meta"]["file"] is None
    json.dumps(res.report, allow_nan=False)


# ----------------------------------------------------------------------------------------- fraction

def _result(n_valid: int, n_failed: int) -> ValidationResult:
    valid = [f"v{i}" for i in range(n_valid)]
    failed = {f"x{i}": [{"expectation": "t_step", "column": "t", "reason": "bad", "rows": []}]
              for i in range(n_failed)}
    n = n_valid + n_failed
    rep = {"n_flights": n, "n_valid": n_valid, "n_failed": n_failed,
           "failed_fraction": n_failed / n if n else 0.0}
    return ValidationResult(valid, failed, rep)


def test_check_failed_fraction(clean_result, missing_column_result, cfg):
    check_failed_fraction(clean_result, cfg)  # nothing failed
    with pytest.raises(HexfdiError, match="no valid flight"):
        check_failed_fraction(missing_column_result, cfg)
    check_failed_fraction(_result(2, 2), cfg)  # exactly 0.5 is allowed
    with pytest.raises(HexfdiError, match="3 of 5 flights failed"):
        check_failed_fraction(_result(2, 3), cfg)
    check_failed_fraction(_result(2, 3), ValidationConfig(max_failed_fraction=0.6))
    with pytest.raises(HexfdiError, match="no flights"):
        check_failed_fraction(_result(0, 0), cfg)


# ----------------------------------------------------------------------------------------- params

def test_config_from_params():
    assert ValidationConfig.from_params(None) == ValidationConfig()
    cfg = ValidationConfig.from_params({"rate_limit_rad_s": 20, "max_rows_reported": 5})
    assert cfg.rate_limit_rad_s == 20.0 and cfg.max_rows_reported == 5
    with pytest.raises(ParamError, match="validate.max_flights") as e:
        ValidationConfig.from_params({"max_flights": 3})
    assert e.value.name == "validate.max_flights"
    for key, bad in [("max_failed_fraction", 1.5), ("sample_rate_hz", 0), ("grid_tolerance_s", "x"),
                     ("max_rows_reported", 2.5), ("min_duration_s", float("nan")), ("grid_tolerance_s", 0.02)]:
        with pytest.raises(ParamError) as e:
            ValidationConfig.from_params({key: bad})
        assert e.value.name == f"validate.{key}"
    with pytest.raises(ParamError, match="validate"):
        ValidationConfig.from_params([1, 2])


def test_keep_valid_quarantines_failing_flights_with_the_suites_reason(cfg):
    """What `hexfdi score` and `hexfdi ingest` read through: the same suite, failing flights moved
    to quarantine (earlier entries and warnings kept)."""
    from pipeline.prep.validation import keep_valid
    from pipeline.sources.table import IngestResult

    table, meta = inject_25hz(*clean())
    before = IngestResult(table, meta, [{"file": "x.csv", "reason": "empty file"}], [{"file": "y.csv", "warning": "w"}])
    res = keep_valid(before, cfg)
    assert sorted(res.meta["flight_id"]) == [HEALTHY, FAULTY]
    assert set(res.table["flight_id"]) == {FAULTY, HEALTHY}
    assert res.quarantine[0] == {"file": "x.csv", "reason": "empty file"} and res.warnings == before.warnings
    q = res.quarantine[1]
    assert (q["flight_id"], q["file"], q["stage"]) == (OTHER, f"{OTHER}.csv", "validate")
    assert q["reason"].startswith("t_step: ") and "dt=0.04" in q["reason"]
    empty = IngestResult.empty()
    assert keep_valid(empty, cfg) is empty
