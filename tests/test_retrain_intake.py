"""`hexfdi retrain`'s intake on its own (no DVC, no pipeline): the plan for an incoming folder
where good flights sit beside bad ones. Each bad file is quarantined with a reason that names the
file and the problem, from the ingest readers or the validation suite; the good flight is added.

Bad files: a CSV flight with NaN rates, one logged at 25 Hz, one labelled motor 9 (with an onset,
and without one: unknown rows), a simulated Typhoon H480 (hexacopter) ULog labelled motor 9; and a
labels.csv that cannot be read, which is quarantined itself while the flights are still checked.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import CALM, QUICK_SIM, merged

from pipeline.common.params import load_params
from pipeline.ops import retrain as rt
from pipeline.sources.table import SIGNALS

ROOT = Path(__file__).resolve().parents[1]
HEADER = "file,fault_motor,fault_onset_s,fault_severity\n"


def _csv_flight(path: Path, rate_hz: float = 50.0, n: int = 300, seed: int = 0, nan_rows: slice | None = None):
    """A CSV flight of small random rates (rad/s), ``n`` rows at ``rate_hz``; NaN roll rates on
    ``nan_rows``."""
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"t": np.arange(n) / rate_hz, **{c: rng.normal(0, 0.05, n) for c in SIGNALS}})
    if nan_rows is not None:
        df.loc[df.index[nan_rows], "roll_rate"] = np.nan
    df.to_csv(path, index=False)


@pytest.fixture(scope="module")
def hexa_ulog(tmp_path_factory) -> Path:
    """A short calm healthy Typhoon H480 flight (6 motors) as a PX4 ULog."""
    from pipeline.sim.dataset import simulate_dataset
    from pipeline.sim.ulog_writer import write_flight_ulog

    r = simulate_dataset(merged(QUICK_SIM, CALM), flights=1, fault_motor=0, progress=False)[0]
    assert r.n_motors == 6
    path = tmp_path_factory.mktemp("hexa") / "hexa.ulg"
    write_flight_ulog(r, path)
    return path


@pytest.fixture
def params() -> dict:
    return load_params(ROOT / "params.yaml")


def _plan(tmp_path: Path, incoming: Path, params: dict):
    layout = rt.Layout.of(tmp_path / "repo", params)
    items, notes = rt.plan(incoming, layout, params, "RUN")
    return layout, {Path(it.src).name: it for it in items}, notes


def test_bad_flights_are_quarantined_with_their_reason_beside_a_good_one(tmp_path, params, hexa_ulog):
    incoming = tmp_path / "incoming"
    incoming.mkdir()
    _csv_flight(incoming / "good.csv", seed=1)
    _csv_flight(incoming / "nan.csv", seed=2, nan_rows=slice(100, 105))
    _csv_flight(incoming / "slow.csv", seed=3, rate_hz=25.0)
    _csv_flight(incoming / "motor9.csv", seed=4)
    _csv_flight(incoming / "motor9_no_onset.csv", seed=5)
    shutil.copy2(hexa_ulog, incoming / "hexa9.ulg")
    (incoming / "labels.csv").write_text(HEADER + "good.csv,0,,\nmotor9.csv,9,3.0,0.0\nmotor9_no_onset.csv,9,,\n"
                                         "hexa9.ulg,9,3.0,0.0\n")
    _, items, notes = _plan(tmp_path, incoming, params)

    assert set(items) == {"good.csv", "nan.csv", "slow.csv", "motor9.csv", "motor9_no_onset.csv", "hexa9.ulg"}
    good = items["good.csv"]
    assert good.kind == "add" and good.flights == ["good"] and good.reason == ""
    assert good.label["fault_motor"] == 0
    bad = {name: it for name, it in items.items() if name != "good.csv"}
    assert all(it.kind == "quarantine" and it.flights == [] for it in bad.values())
    assert all(it.reason.split(": ")[0].endswith(name) for name, it in bad.items())   # each names its file

    assert bad["nan.csv"].reason.startswith("validation of nan.csv: flight nan: not_null:roll_rate: 5 rows: "
                                            "null/NaN roll_rate")
    assert "roll_rate=nan at t=2 s" in bad["nan.csv"].reason
    slow = bad["slow.csv"].reason
    assert slow.startswith("validation of slow.csv: flight slow: t_step: ") and "t step not 0.02 +- 0.001 s (50 Hz)" \
        in slow and "dt=0.04" in slow
    m9 = bad["motor9.csv"].reason
    assert m9.startswith("validation of motor9.csv: flight motor9: ")
    assert "label_values" in m9 and "label not in {-1, 0..8}" in m9 and "label=9 at t=3 s" in m9
    assert "flight_motor: meta fault_motor 9 is not a motor of the flight" in m9
    # no onset: the rows are unknown (-1), which the row checks accept; the motor number is not
    assert bad["motor9_no_onset.csv"].reason == (
        "validation of motor9_no_onset.csv: flight motor9_no_onset: flight_motor: meta fault_motor 9 is not a "
        "motor of the flight (above its n_motors, 8 when unknown)")
    assert bad["hexa9.ulg"].reason.startswith("ingest of hexa9.ulg: labels.csv names motor 9 but the airframe")
    assert "has 6 motors" in bad["hexa9.ulg"].reason
    assert notes == []


def test_the_hexa_log_with_a_valid_motor_is_added(tmp_path, params, hexa_ulog):
    incoming = tmp_path / "incoming"
    incoming.mkdir()
    shutil.copy2(hexa_ulog, incoming / "hexa.ulg")
    (incoming / "labels.csv").write_text(HEADER + "hexa.ulg,0,,\n")
    _, items, _ = _plan(tmp_path, incoming, params)
    assert items["hexa.ulg"].kind == "add" and items["hexa.ulg"].flights, items["hexa.ulg"].reason


@pytest.mark.parametrize("text, problem", [
    ("file,fault_motor,fault_onset_s\ngood.csv,zero,\n", "fault_motor must be an integer (0 = healthy, 1..N the failed motor, "
     "-1 unknown), row 2 has 'zero'"),
    ("file,onset\ngood.csv,3.0\n", "labels need columns file, fault_motor, fault_onset_s; missing ['fault_motor']"),
    (HEADER + "good.csv,0,,\ngood.csv,2,3.0,\n", "more than one row for good.csv"),
])
def test_a_malformed_labels_csv_is_quarantined_and_the_good_flight_still_added(tmp_path, params, text, problem):
    incoming = tmp_path / "incoming"
    incoming.mkdir()
    _csv_flight(incoming / "good.csv", seed=1)
    labels = incoming / "labels.csv"
    labels.write_text(text)
    layout, items, notes = _plan(tmp_path, incoming, params)

    q = items["labels.csv"]
    assert q.kind == "quarantine" and q.reason == f"labels: {labels}: {problem}"
    assert Path(q.dst).parent == layout.quarantine_root / "RUN"
    assert items["good.csv"].kind == "add" and items["good.csv"].flights == ["good"]
    assert items["good.csv"].label is None                                # no row of it is used
    assert notes == [f"{labels}: not used ({labels}: {problem}); the flight files are checked and added "
                     f"without label rows"]

    # carried out: the labels.csv lands in the quarantine with its reason file, the flight in real
    journal = {"run_id": "RUN", "items": [it.to_dict() for it in items.values()]}
    rt.apply_moves(journal, layout)
    assert (layout.real_dir / "good.csv").exists() and not (incoming / "good.csv").exists()
    kept = Path(q.dst)
    assert kept.read_text() == text and not labels.exists()
    reason = json.loads(kept.with_name(kept.name + ".reason.json").read_text())
    assert reason["file"] == str(labels) and reason["kind"] == "quarantine" and problem in reason["reason"]
