"""The ingest step over a user's raw folder: ULog and CSV flights side by side, bad files quarantined."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.prep.ingest import ingest_folder, tidy_meta
from pipeline.sources.table import SIGNALS, TABLE_COLUMNS

DATA = Path(__file__).parent / "data" / "ulog"


def _csv_flight(path: Path, n: int = 300) -> None:
    df = pd.DataFrame({"t": np.arange(n) / 50.0, **{c: np.zeros(n) for c in SIGNALS}})
    df.to_csv(path, index=False)


def test_real_folder_with_ulog_csv_labels_and_junk(tmp_path):
    shutil.copy(DATA / "pyulog_sample_px4_events.ulg", tmp_path / "events.ulg")
    _csv_flight(tmp_path / "bench_a.csv")
    (tmp_path / "broken.ulg").write_bytes(b"ULog\x01\x12\x35garbage")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "labels.csv").write_text("file,fault_motor,fault_onset_s\nevents.ulg,0,\nbench_a.csv,2,3.0\n")
    res = ingest_folder(tmp_path, {"ulog": {"airborne_only": True}})
    meta = tidy_meta(res.meta)
    assert sorted(meta["flight_id"]) == ["bench_a", "events"]
    assert sorted(Path(q["file"]).name for q in res.quarantine) == ["broken.ulg", "empty.csv"]
    assert all(q["reason"] for q in res.quarantine)
    assert list(res.table.columns) == TABLE_COLUMNS
    a = res.table[res.table["flight_id"] == "bench_a"]
    assert (a.loc[a["t"] < 3.0, "label"] == 0).all() and (a.loc[a["t"] >= 3.0, "label"] == 2).all()
    ev = res.table[res.table["flight_id"] == "events"]
    assert (ev["label"] == 0).all()  # labels.csv says healthy
    assert meta.set_index("flight_id").loc["events", "source"] == "ulog"


def test_cli_simulate_ulog_then_ingest(tmp_path, capsys):
    """`hexfdi simulate --format ulog` writes PX4 logs whose labels come back through ingest."""
    import yaml
    from conftest import CALM, QUICK_SIM, merged

    from pipeline.cli import main

    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"simulate": merged(QUICK_SIM, CALM), "ingest": {"ulog": {"airborne_only": True}}}))
    out = tmp_path / "sim"
    assert main(["simulate", "--params", str(params), "--out", str(out), "--flights", "2", "--format", "ulog"]) == 0
    assert sorted(p.name for p in out.glob("*.ulg")) == ["sim-7-0.ulg", "sim-7-1.ulg"]
    assert main(["ingest", "--params", str(params), "--out", str(tmp_path / "f.parquet"), str(out)]) == 0
    table = pd.read_parquet(tmp_path / "f.parquet")
    meta = pd.read_parquet(tmp_path / "f_meta.parquet").set_index("flight_id")
    assert meta.loc["sim-7-1", "fault_motor"] == 1 and meta.loc["sim-7-0", "fault_motor"] == 0
    faulty = table[table["flight_id"] == "sim-7-1"]
    assert set(faulty["label"].unique()) == {0, 1}


def test_cli_ingest_applies_the_validation_suite(tmp_path, capsys):
    """`hexfdi ingest` runs the validate stage's suite: a 25 Hz flight is quarantined with the
    suite's reason, a file whose t runs backwards is refused naming it, the good flight is written."""
    from pipeline.cli import main

    raw = tmp_path / "raw"
    raw.mkdir()
    _csv_flight(raw / "good.csv")
    slow = pd.DataFrame({"t": np.arange(150) / 25.0, **{c: np.zeros(150) for c in SIGNALS}})
    slow.to_csv(raw / "slow.csv", index=False)
    pd.read_csv(raw / "good.csv").iloc[::-1].to_csv(raw / "back.csv", index=False)
    out = tmp_path / "f.parquet"
    assert main(["ingest", "--out", str(out), str(raw)]) == 0
    err = capsys.readouterr().err
    assert f"quarantined {raw / 'slow.csv'} (flight slow): t_step: " in err
    assert f"quarantined {raw / 'back.csv'}: t is not strictly increasing" in err
    assert set(pd.read_parquet(out)["flight_id"]) == {"good"}
    assert pd.read_parquet(tmp_path / "f_meta.parquet")["flight_id"].tolist() == ["good"]
    (raw / "good.csv").unlink()
    assert main(["ingest", "--out", str(tmp_path / "g.parquet"), str(raw)]) == 1


def test_labels_rows_that_match_no_file_warn(tmp_path):
    _csv_flight(tmp_path / "a.csv")
    (tmp_path / "labels.csv").write_text("file,fault_motor,fault_onset_s\na.csv,0,\nnone.ulg,2,3.0\n")
    res = ingest_folder(tmp_path)
    assert res.warnings == [{"file": str(tmp_path / "labels.csv"), "warning": "line 3 (none.ulg) matches no flight file here"}]
