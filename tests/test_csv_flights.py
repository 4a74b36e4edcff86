"""The CSV flight reader (pipeline/sources/csv_flights.py) on tiny flights built here: manifest
rows matched by file or flight_id, labels from the label column, the manifest warnings, `t` that
is not strictly increasing, and flights cut at data gaps as the ULog reader cuts logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.sources.csv_flights import labels_from_column, read_csv_folder, read_flight_csv
from pipeline.sources.table import (
    SIGNALS,
    TABLE_COLUMNS,
    IngestResult,
    SegmentRule,
    concat,
    drop_short_segments,
    split_segments,
)

RATE = 50.0  # Hz


def flight(n: int = 200, motor: int = 0, onset_s: float | None = None, t0: float = 0.0, label: bool = True,
           seed: int = 0) -> pd.DataFrame:
    """A flight CSV frame: n rows at 50 Hz from t0 (s), small random rates (rad/s), and a label
    column (0, then ``motor`` from ``onset_s``) unless ``label`` is False."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) / RATE
    df = pd.DataFrame({"t": t, **{c: rng.normal(0.0, 0.1, n) for c in SIGNALS}})
    if label:
        lab = np.zeros(n, dtype=int)
        if motor:
            lab[t >= onset_s - 1e-9] = motor
        df["label"] = lab
    return df


def write(folder: Path, **flights: pd.DataFrame) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for stem, df in flights.items():
        df.to_csv(folder / f"{stem}.csv", index=False)
    return folder


def manifest(folder: Path, rows: list[dict]) -> None:
    pd.DataFrame(rows).to_csv(folder / "manifest.csv", index=False)


def warnings_of(res: IngestResult) -> list[tuple[str, str]]:
    return [(Path(w["file"]).name, w["warning"]) for w in res.warnings]


# ------------------------------------------------------------------------------------ manifest

def test_manifest_rows_match_by_flight_id_without_a_file_column(tmp_path):
    folder = write(tmp_path, a=flight(motor=3, onset_s=2.0), b=flight(seed=1))
    manifest(folder, [{"flight_id": "a", "n_motors": 6, "airframe": "hexa", "fault_motor": 3, "fault_onset_s": 2.0},
                      {"flight_id": "b", "n_motors": 6, "airframe": "hexa", "fault_motor": 0}])
    res = read_csv_folder(folder)
    assert res.quarantine == [] and res.warnings == []
    meta = res.meta.set_index("flight_id")
    assert meta.loc["a", "fault_motor"] == 3 and meta.loc["a", "fault_onset_s"] == 2.0
    assert meta.loc["b", "fault_motor"] == 0 and (meta["n_motors"] == 6).all() and (meta["airframe"] == "hexa").all()
    assert (meta["label_source"] == "manifest.csv").all()
    assert list(res.table.columns) == TABLE_COLUMNS


def test_manifest_rows_match_by_file_and_the_file_wins(tmp_path):
    """A row with `file` matches that file only (its flight_id names the flight); the
    simulator's manifests are of this kind."""
    folder = write(tmp_path, x=flight(), y=flight(seed=1))
    manifest(folder, [{"flight_id": "sim-1-0", "file": "x.csv", "fault_motor": 0},
                      {"flight_id": "y", "file": "y.csv", "fault_motor": 0}])
    res = read_csv_folder(folder)
    assert res.warnings == [] and sorted(res.meta["flight_id"]) == ["sim-1-0", "y"]
    assert set(res.table["flight_id"]) == {"sim-1-0", "y"}


def test_manifest_row_without_a_file_warns(tmp_path):
    folder = write(tmp_path, a=flight(), b=flight(seed=1))
    manifest(folder, [{"flight_id": "a", "fault_motor": 0}, {"flight_id": "ghost", "fault_motor": 2}])
    res = read_csv_folder(folder)
    assert sorted(res.meta["flight_id"]) == ["a", "b"] and res.quarantine == []
    w = warnings_of(res)
    assert ("manifest.csv", "line 3 (flight_id ghost) matches no flight CSV here") in w
    assert len(w) == 2  # and b.csv has no row


def test_file_without_a_manifest_row_warns(tmp_path):
    folder = write(tmp_path, a=flight(), b=flight(seed=1))
    manifest(folder, [{"flight_id": "a", "fault_motor": 0}])
    res = read_csv_folder(folder)
    (w,) = warnings_of(res)
    assert w[0] == "b.csv" and "no row of" in w[1] and "manifest.csv" in w[1]
    meta = res.meta.set_index("flight_id")
    assert meta.loc["b", "label_source"] == "label column"  # still labelled, from its own column


def test_manifest_that_matches_nothing_is_one_warning(tmp_path):
    folder = write(tmp_path, a=flight(), b=flight(seed=1))
    manifest(folder, [{"flight_id": "x1", "fault_motor": 0}, {"flight_id": "x2", "fault_motor": 1},
                      {"file": "x3.csv", "fault_motor": 0}])
    res = read_csv_folder(folder)
    (w,) = warnings_of(res)
    assert w[0] == "manifest.csv"
    assert "none of its 3 rows matches" in w[1] and "flight_id x1" in w[1] and "a.csv" in w[1]
    assert sorted(res.meta["flight_id"]) == ["a", "b"] and (res.meta["label_source"] == "label column").all()


def test_unusable_manifests_are_quarantined_and_logs_rows_left_alone(tmp_path):
    folder = write(tmp_path / "dup", a=flight(), b=flight(seed=1))
    manifest(folder, [{"flight_id": "a", "fault_motor": 0}, {"file": "a.csv", "fault_motor": 2},
                      {"flight_id": "b", "fault_motor": 0}])
    res = read_csv_folder(folder)
    (q,) = res.quarantine
    assert Path(q["file"]).name == "a.csv" and "lines 2, 3" in q["reason"]
    assert list(res.meta["flight_id"]) == ["b"]

    folder = write(tmp_path / "nokey", a=flight())
    manifest(folder, [{"fault_motor": 0}])
    res = read_csv_folder(folder)
    assert [Path(q["file"]).name for q in res.quarantine] == ["manifest.csv"]
    assert "neither a file nor a flight_id column" in res.quarantine[0]["reason"]
    assert list(res.meta["flight_id"]) == ["a"]

    folder = write(tmp_path / "mixed", a=flight())
    (folder / "log.ulg").write_bytes(b"")
    manifest(folder, [{"flight_id": "a", "file": "a.csv"}, {"flight_id": "log", "file": "log.ulg"}])
    assert read_csv_folder(folder).warnings == []  # the .ulg row is the ULog reader's business


# ------------------------------------------------------------------------------------ labels

def test_labels_from_the_label_column_when_no_metadata_gives_them(tmp_path):
    unknown = flight(motor=2, onset_s=1.0)
    unknown.loc[unknown["t"] >= 1.0, "label"] = -1
    folder = write(tmp_path, faulty=flight(motor=4, onset_s=2.5), healthy=flight(seed=1), unknown=unknown,
                   bare=flight(label=False, seed=2))
    res = read_csv_folder(folder)
    assert res.warnings == [] and res.quarantine == []
    meta = res.meta.set_index("flight_id")
    assert (meta.loc["faulty", "fault_motor"], meta.loc["faulty", "fault_onset_s"]) == (4, 2.5)
    assert meta.loc["faulty", "label_source"] == "label column"
    assert meta.loc["healthy", "fault_motor"] == 0 and np.isnan(meta.loc["healthy", "fault_onset_s"])
    assert meta.loc["healthy", "label_source"] == "label column"
    for fid in ("unknown", "bare"):  # first non-zero label -1, or no column: unknown
        assert np.isnan(meta.loc[fid, "fault_motor"]) and meta.loc[fid, "label_source"] == "none"
    assert (res.table.loc[res.table["flight_id"] == "bare", "label"] == -1).all()


def test_metadata_wins_and_a_missing_onset_comes_from_the_label_column(tmp_path):
    folder = write(tmp_path, a=flight(motor=4, onset_s=2.5), b=flight(motor=1, onset_s=1.0))
    (folder / "labels.csv").write_text("file,fault_motor,fault_onset_s\na.csv,4,\nb,1,1.0\n")
    meta = read_csv_folder(folder).meta.set_index("flight_id")
    assert meta.loc["a", "fault_onset_s"] == 2.5
    assert meta.loc["a", "label_source"] == "labels.csv, onset from the label column"
    assert meta.loc["b", "label_source"] == "labels.csv"  # matched by stem too


def test_labels_from_column_rules():
    t = np.arange(5) / RATE
    assert labels_from_column(t, np.array([0, 0, 0, 0, 0])) == (0.0, None)
    assert labels_from_column(t, np.array([0, 0, 3, 3, 3])) == (3.0, 0.04)
    assert labels_from_column(t, np.array([0, -1, 3, 3, 3])) == (None, None)
    assert labels_from_column(t[:0], np.array([], dtype=int)) == (None, None)


@pytest.mark.parametrize("column", ["t", "pitch_rate"])
def test_text_in_a_numeric_column_is_refused_naming_the_column_and_the_row(tmp_path, column):
    bad = flight()
    bad[column] = bad[column].astype(object)
    bad.loc[40, column] = "abc"
    folder = write(tmp_path, bad=bad, good=flight(seed=1))
    res = read_csv_folder(folder)
    (q,) = res.quarantine
    assert q["file"] == str(folder / "bad.csv") and f"column {column} has non-numeric values (row 42)" in q["reason"]
    assert list(res.meta["flight_id"]) == ["good"]  # the other file goes on


# ------------------------------------------------------------------------------------ time

@pytest.mark.parametrize("how", ["backwards", "repeated", "one_swap"])
def test_t_not_strictly_increasing_is_refused_naming_the_file(tmp_path, how):
    bad = flight()
    if how == "backwards":
        bad = bad.iloc[::-1]
    elif how == "repeated":
        bad.loc[100, "t"] = bad.loc[99, "t"]
    else:
        bad.loc[[60, 61], "t"] = bad.loc[[61, 60], "t"].to_numpy()
    folder = write(tmp_path, bad=bad, good=flight(seed=1))
    res = read_csv_folder(folder)
    (q,) = res.quarantine
    assert q["file"] == str(folder / "bad.csv") and "t is not strictly increasing" in q["reason"]
    assert list(res.meta["flight_id"]) == ["good"]  # the other file goes on
    swap = "line 63 goes back to t=1.2 s after t=1.22 s on line 62"
    with pytest.raises(ValueError, match=swap if how == "one_swap" else "not strictly"):
        read_flight_csv(folder / "bad.csv")


def test_a_data_gap_cuts_the_flight_into_segments(tmp_path):
    """3 s, a 4 s gap, 3 s with motor 2 failing at 8.0 s: two flights; the first ends before
    the onset, so it is healthy."""
    f = pd.concat([flight(150, motor=0), flight(150, motor=2, onset_s=8.0, t0=7.0, seed=1)], ignore_index=True)
    folder = write(tmp_path, g=f)
    manifest(folder, [{"flight_id": "g", "n_motors": 6, "fault_motor": 2, "fault_onset_s": 8.0}])
    res = read_csv_folder(folder, segments=SegmentRule(max_gap_s=0.2, min_segment_s=1.0))
    meta = res.meta.set_index("flight_id")
    assert list(meta.index) == ["g-seg1", "g-seg2"]
    assert meta.loc["g-seg1", "fault_motor"] == 0 and np.isnan(meta.loc["g-seg1", "fault_onset_s"])
    assert (meta.loc["g-seg2", "fault_motor"], meta.loc["g-seg2", "fault_onset_s"]) == (2, 8.0)
    seg1 = res.table[res.table["flight_id"] == "g-seg1"]
    seg2 = res.table[res.table["flight_id"] == "g-seg2"]
    assert len(seg1) == len(seg2) == 150 and seg2["t"].min() == 7.0
    (w,) = warnings_of(res)
    assert w[0] == "g.csv" and "split between t=2.98 s and t=7.00 s" in w[1] and "data gap of 4.02 s" in w[1]


def test_short_pieces_of_a_cut_flight_are_dropped_with_a_warning(tmp_path):
    f = pd.concat([flight(150), flight(20, t0=5.0, seed=1), flight(150, t0=8.0, seed=2)], ignore_index=True)
    folder = write(tmp_path, g=f, tiny=pd.concat([flight(20), flight(20, t0=3.0)], ignore_index=True))
    res = read_csv_folder(folder, segments=SegmentRule(max_gap_s=0.2, min_segment_s=1.0))
    assert list(res.meta["flight_id"]) == ["g-seg1", "g-seg2"]
    assert res.table.loc[res.table["flight_id"] == "g-seg2", "t"].min() == 8.0
    dropped = [w for f, w in warnings_of(res) if f == "g.csv" and "dropped" in w]
    assert dropped == ["segment t=5.00..5.38 s (0.38 s) is shorter than min_segment_s=1 s: dropped"]
    (q,) = res.quarantine  # every piece too short: the file is unusable, and says why
    assert Path(q["file"]).name == "tiny.csv" and "none of at least min_segment_s=1 s" in q["reason"]


def test_a_stretch_on_the_ground_cuts_the_flight(tmp_path):
    f = flight(400)
    f["airborne"] = ((f["t"] < 3.0) | (f["t"] >= 5.0)).astype(int)
    res = read_csv_folder(write(tmp_path, f=f), segments=SegmentRule(max_gap_s=0.2, min_segment_s=1.0))
    assert list(res.meta["flight_id"]) == ["f-seg1", "f-seg2"]
    assert "not airborne (column airborne) (100 rows)" in res.warnings[0]["warning"]


def test_split_helpers_leave_an_uncut_flight_whole():
    t = np.arange(30) / RATE  # 0.58 s: shorter than any minimum, yet not cut, so not dropped
    runs, notes = split_segments(t, None, SegmentRule(max_gap_s=0.2, min_segment_s=2.0))
    kept, dropped = drop_short_segments(runs, t, SegmentRule(max_gap_s=0.2, min_segment_s=2.0))
    assert len(kept) == 1 and len(kept[0]) == 30 and notes == dropped == []
    nan_t = t.copy()
    nan_t[10] = np.nan  # left to the validation suite (not_null:t), not a cut
    assert len(split_segments(nan_t, None, SegmentRule())[0]) == 1


def test_concat_quarantines_a_flight_id_taken_by_an_earlier_source(tmp_path):
    a = read_csv_folder(write(tmp_path / "one", x=flight()))
    b = read_csv_folder(write(tmp_path / "two", x=flight(seed=1), y=flight(seed=2)))
    res = concat([a, b])
    assert sorted(res.meta["flight_id"]) == ["x", "y"] and len(res.table) == 400
    (q,) = res.quarantine
    assert q["file"] == str(tmp_path / "two" / "x.csv") and str(tmp_path / "one" / "x.csv") in q["reason"]
