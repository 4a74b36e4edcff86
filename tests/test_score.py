"""`hexfdi score` and `hexfdi profile` on an exported detector (a small real one trained here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import CALM, QUICK_SIM, merged, train_small_detector

from pipeline.cli import main
from pipeline.sim.dataset import simulate_dataset, write_dataset


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """Simulated flights (healthy + each motor, twice), a detector trained on the first set, exported."""
    root = tmp_path_factory.mktemp("score")
    params = merged(QUICK_SIM, CALM)
    train_small_detector(root / "train", root / "detector.npz", params, flights=14, seed=1, max_epochs=2,
                         n_estimators=10)
    write_dataset(simulate_dataset(params, flights=7, seed=2), root / "test")
    return root


def test_score_reports_verdicts_and_summary(setup, capsys):
    out = setup / "report.json"
    assert main(["score", "--model", str(setup / "detector.npz"), "--out", str(out), str(setup / "test")]) == 0
    rep = json.loads(out.read_text())
    flights = {r["flight_id"]: r for r in rep["flights"]}
    assert len(flights) == 7 and all(r["status"] == "scored" for r in flights.values())
    assert flights["sim-2-0"]["true_motor"] == 0
    for i in range(1, 7):
        r = flights[f"sim-2-{i}"]
        assert r["true_motor"] == i and r["onset_s"] > 0
        if r["outcome"] == "correct":
            assert r["alarm_motor"] == i and r["delay_steps"] >= 0 and r["alarm_t_s"] >= r["onset_s"]
    s = rep["summary"]
    assert s["flights"] == 7 and s["correct"] >= 4  # a tiny detector, still most stops are named
    assert s["correct"] + s["wrong_motor"] + s["missed"] + s["false_alarms"] + s["true_negatives"] == 7
    assert "scored 7 of 7 flights" in capsys.readouterr().err


def test_score_csv_format_bad_file_and_wrong_airframe(setup, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,roll_rate\n0,1\n")
    quad = write_dataset(simulate_dataset(merged(QUICK_SIM, CALM), flights=1, airframe="quad_x"), tmp_path / "quad")
    out = tmp_path / "r.csv"
    rc = main(["score", "--model", str(setup / "detector.npz"), "--format", "csv", "--out", str(out), str(bad),
               str(tmp_path / "quad"), str(setup / "test" / "sim-2-3.csv")])
    assert rc == 0
    df = pd.read_csv(out)
    by = {Path(f).name: r for f, r in zip(df["file"], df.to_dict("records"))}
    assert by["bad.csv"]["status"] == "error" and "missing columns" in by["bad.csv"]["error"]
    assert by["sim-7-0.csv"]["status"] == "refused" and "4" in by["sim-7-0.csv"]["error"]
    assert by["sim-2-3.csv"]["status"] == "scored"
    # nothing scorable -> non-zero exit
    assert main(["score", "--model", str(setup / "detector.npz"), "--out", str(tmp_path / "x.json"), str(bad)]) == 1


def test_profile_cli_runs_with_numpy_only(setup, tmp_path):
    """`hexfdi profile` in a subprocess where torch, sklearn, scipy and pandas cannot be imported."""
    blocker = (
        "import sys\n"
        "class B:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'sklearn', 'scipy', 'pandas', 'joblib', 'mlflow', 'yaml'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, B())\n"
        "from pipeline.cli import main\n"
        f"sys.exit(main(['profile', '--model', {str(setup / 'detector.npz')!r}, '--windows', '50', "
        f"'--out', {str(tmp_path / 'lat.json')!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", blocker], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((tmp_path / "lat.json").read_text())
    assert rep["windows"] == 50 and rep["window_source"] == "synthetic"
    assert rep["models"]["runtime_streaming"]["p50_ms"] > 0
    assert "runtime_streaming" in proc.stdout


def test_ground_segments_are_never_scored(setup, tmp_path):
    """A log whose long ground segment holds a failure-like transient (a real motor stop's rates,
    replayed while on the ground) raises no alarm when the log says it is on the ground, by an
    `airborne` column or the manifest's liftoff_s; the same rows scored as airborne do alarm."""
    man = pd.read_csv(setup / "test" / "manifest.csv")
    row = man[man["fault_motor"] == 3].iloc[0]
    faulty = pd.read_csv(setup / "test" / row["file"])
    transient = faulty[faulty["t"] >= row["fault_onset_s"]]
    healthy = pd.read_csv(setup / "test" / man[man["fault_motor"] == 0].iloc[0]["file"])
    cols = ["roll_rate", "pitch_rate", "yaw_rate", "roll_rate_sp", "pitch_rate_sp", "yaw_rate_sp"]
    idle = pd.DataFrame({c: np.zeros(500) for c in cols})                     # 10 s standing still
    parts = [idle, transient[cols], healthy[cols]]
    log = pd.concat(parts, ignore_index=True)
    log.insert(0, "t", np.arange(len(log)) / 50.0)
    n_ground = len(idle) + len(transient)
    liftoff_s = n_ground / 50.0
    model = str(setup / "detector.npz")

    def score(folder: Path) -> dict:
        out = folder / "report.json"
        assert main(["score", "--model", model, "--out", str(out), str(folder)]) == 0
        (r,) = json.loads(out.read_text())["flights"]
        return r

    as_air = tmp_path / "as_airborne"
    as_air.mkdir()
    log.to_csv(as_air / "f.csv", index=False)
    r = score(as_air)
    assert r["verdict"] != "healthy" and r["alarm_t_s"] < liftoff_s      # the transient alarms when scored
    by_column = tmp_path / "by_column"
    by_column.mkdir()
    log.assign(airborne=(np.arange(len(log)) >= n_ground).astype(int)).to_csv(by_column / "f.csv", index=False)
    r = score(by_column)
    assert r["verdict"] == "healthy" and r["duration_s"] < (len(log) - n_ground) / 50.0
    by_manifest = tmp_path / "by_manifest"
    by_manifest.mkdir()
    log.to_csv(by_manifest / "f.csv", index=False)
    pd.DataFrame([{"flight_id": "f", "file": "f.csv", "fault_motor": 0, "liftoff_s": liftoff_s}]).to_csv(
        by_manifest / "manifest.csv", index=False)
    r = score(by_manifest)
    assert r["verdict"] == "healthy" and r["outcome"] == "true_negative"


def _copies(setup, folder: Path) -> dict:
    """Copies of one simulated faulty flight (motor 3), as the validation suite sees them: fine,
    at 25 Hz, with a 4 s gap before the onset, with roll_rate at 1e5 rad/s, labelled motor 9 on
    the hexa, and with t running backwards; plus a manifest keyed by flight_id (no file column)."""
    man = pd.read_csv(setup / "test" / "manifest.csv")
    row = man[man["fault_motor"] == 3].iloc[0]
    f = pd.read_csv(setup / "test" / row["file"])
    gap_at = row["liftoff_s"] + 2.2  # s: both pieces longer than the 1 s minimum, the onset in the second
    assert gap_at + 0.1 < row["fault_onset_s"]
    gap = f.copy()
    gap.loc[gap["t"] >= gap_at, "t"] += 4.0
    fast = f.copy()
    fast.loc[fast["t"] >= 2.0, "roll_rate"] = 1e5
    nine = f.copy()
    nine.loc[nine["label"] > 0, "label"] = 9
    cases = {"fine": f, "hz25": f.iloc[::2], "gap": gap, "fast": fast, "nine": nine, "backwards": f.iloc[::-1]}
    folder.mkdir()
    rows = []
    for name, df in cases.items():
        df.to_csv(folder / f"{name}.csv", index=False)
        rows.append({**row.drop("file").to_dict(), "flight_id": name,
                     "fault_onset_s": row["fault_onset_s"] + (4.0 if name == "gap" else 0.0)})
    pd.DataFrame(rows).to_csv(folder / "manifest.csv", index=False)
    return row


def _params(tmp_path: Path) -> Path:
    import yaml

    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump({"ingest": {"ulog": {"max_gap_s": 0.2, "min_segment_s": 1.0}},
                                 "validate": {"min_duration_s": 1.0}}))
    return p


def test_score_applies_the_validation_suite_to_csv_flights(setup, tmp_path, capsys):
    row = _copies(setup, tmp_path / "copies")
    out = tmp_path / "report.json"
    rc = main(["score", "--model", str(setup / "detector.npz"), "--params", str(_params(tmp_path)), "--out", str(out),
               str(tmp_path / "copies")])
    assert rc == 0
    rep = json.loads(out.read_text())
    by = {r["flight_id"] or Path(r["file"]).stem: r for r in rep["flights"]}
    assert sorted(by) == ["backwards", "fast", "fine", "gap-seg1", "gap-seg2", "hz25", "nine"]
    # the manifest matched by flight_id: the fine copy is labelled, not "unlabelled"
    assert by["fine"]["status"] == "scored" and by["fine"]["true_motor"] == 3 and by["fine"]["outcome"] != "unlabelled"
    # the suite's reasons, not a verdict
    for fid, expectation, said in (("hz25", "t_step", "t step not 0.02"), ("fast", "range:roll_rate", "beyond +-35"),
                                   ("nine", "label_values", "label=9")):
        r = by[fid]
        assert r["status"] == "quarantined" and r["verdict"] is None and r["windows"] == 0, r
        assert r["error"].startswith(expectation + ":") and said in r["error"], r["error"]
        assert Path(r["file"]).name == f"{fid}.csv"
    # t backwards: refused by the reader, naming the problem
    assert by["backwards"]["status"] == "error" and "t is not strictly increasing" in by["backwards"]["error"]
    # the gap cuts the flight; both segments are scored, the first (before the onset) as healthy
    s1, s2 = by["gap-seg1"], by["gap-seg2"]
    assert s1["status"] == s2["status"] == "scored"
    assert s1["true_motor"] == 0 and s2["true_motor"] == 3 and s2["onset_s"] == pytest.approx(row["fault_onset_s"] + 4)
    assert any("split between" in w["warning"] and w["file"].endswith("gap.csv") for w in rep["warnings"])
    s = rep["summary"]
    assert (s["flights"], s["scored"], s["quarantined"], s["not_scored"]) == (7, 3, 3, 4)
    err = capsys.readouterr().err
    assert "not scored (quarantined)" in err and "hz25.csv hz25: t_step:" in err

    # nothing valid: the same exit code as for files that cannot be read
    for name in ("fine", "gap"):
        (tmp_path / "copies" / f"{name}.csv").unlink()
    assert main(["score", "--model", str(setup / "detector.npz"), "--params", str(_params(tmp_path)),
                 "--out", str(tmp_path / "none.json"), str(tmp_path / "copies")]) == 1


def test_score_takes_labels_from_the_label_column_without_metadata(setup, tmp_path):
    """A lone flight CSV (no manifest, no labels.csv): motor and onset from its label column."""
    man = pd.read_csv(setup / "test" / "manifest.csv")
    row = man[man["fault_motor"] == 5].iloc[0]
    f = pd.read_csv(setup / "test" / row["file"])
    (tmp_path / "lone").mkdir()
    f.to_csv(tmp_path / "lone" / "flight.csv", index=False)
    out = tmp_path / "r.json"
    assert main(["score", "--model", str(setup / "detector.npz"), "--out", str(out), str(tmp_path / "lone")]) == 0
    (r,) = json.loads(out.read_text())["flights"]
    assert r["status"] == "scored" and r["true_motor"] == 5 and r["outcome"] != "unlabelled"
    assert r["onset_s"] == pytest.approx(f.loc[f["label"] > 0, "t"].iloc[0])


# ------------------------------------------------------------- the committed detector, bad inputs

DETECTOR = Path(__file__).resolve().parent / "data" / "monitor" / "detector.npz"


@pytest.fixture(scope="module")
def unlabelled(tmp_path_factory) -> tuple[Path, pd.DataFrame]:
    """Three quick calm flights (healthy, motor 1, motor 2) as lone CSVs: no manifest, no label
    column, so only a labels.csv can say what happened; (their folder, the simulator's manifest)."""
    root = tmp_path_factory.mktemp("unlabelled")
    man = write_dataset(simulate_dataset(merged(QUICK_SIM, CALM), flights=3, seed=2, progress=False), root / "sim")
    (root / "lone").mkdir()
    for f in man["file"]:
        pd.read_csv(root / "sim" / f).drop(columns=["label"]).to_csv(root / "lone" / f, index=False)
    return root / "lone", man


def _refused(capsys, argv: list[str], out: Path) -> str:
    """Run ``hexfdi score argv``: exit 2, no report written, one error line; that line."""
    assert main(argv) == 2
    assert not out.exists()
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("hexfdi score: error: ")]
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("case, said", [
    ("missing", "no such detector file"),
    ("folder", "a folder, not a detector file"),
    ("garbage", "not an .npz archive (no zip header)"),
    ("first_100_bytes", "not a readable .npz archive, truncated or corrupt?"),
    ("half", "not a readable .npz archive, truncated or corrupt?"),
    ("all_but_10_bytes", "not a readable .npz archive, truncated or corrupt?"),
    ("foreign_npz", "not a hexfdi detector file"),
])
def test_a_missing_or_corrupt_model_is_refused_naming_it(unlabelled, tmp_path, capsys, case, said):
    folder, _ = unlabelled
    good = DETECTOR.read_bytes()
    model = tmp_path / "detector.npz"
    if case == "folder":
        model = tmp_path / "models"
        model.mkdir()
    elif case == "garbage":
        model.write_bytes(np.random.default_rng(0).integers(0, 256, len(good), dtype=np.uint8).tobytes())
    elif case == "first_100_bytes":
        model.write_bytes(good[:100])
    elif case == "half":
        model.write_bytes(good[:len(good) // 2])
    elif case == "all_but_10_bytes":
        model.write_bytes(good[:-10])
    elif case == "foreign_npz":
        np.savez(model, weights=np.zeros(3))
    out = tmp_path / "report.json"
    line = _refused(capsys, ["score", "--model", str(model), "--out", str(out), str(folder)], out)
    assert line.startswith(f"hexfdi score: error: --model: {model}: ") and said in line, line


def test_labels_give_the_delay_and_the_outcome_per_flight(unlabelled, tmp_path):
    """labels.csv for lone CSVs: the healthy flight and motor 1 labelled truly, motor 2's flight
    labelled motor 5. The report has per flight the true motor, the onset, the delay (alarm - onset,
    s and 50 Hz steps) and right / wrong; without labels the same flights are unlabelled."""
    folder, man = unlabelled
    onset = {r.file: r.fault_onset_s for r in man.itertuples()}
    labels = tmp_path / "labels.csv"
    pd.DataFrame({"file": ["sim-2-0.csv", "sim-2-1.csv", "sim-2-2.csv"], "fault_motor": [0, 1, 5],
                  "fault_onset_s": [None, onset["sim-2-1.csv"], onset["sim-2-2.csv"]]}).to_csv(labels, index=False)
    out = tmp_path / "report.json"
    assert main(["score", "--model", str(DETECTOR), "--labels", str(labels), "--out", str(out), str(folder)]) == 0
    rep = json.loads(out.read_text())
    by = {Path(r["file"]).name: r for r in rep["flights"]}
    assert all(r["status"] == "scored" for r in by.values()), by
    healthy, right, wrong = by["sim-2-0.csv"], by["sim-2-1.csv"], by["sim-2-2.csv"]
    assert (healthy["true_motor"], healthy["verdict"], healthy["outcome"]) == (0, "healthy", "true_negative")
    assert right["true_motor"] == 1 and right["alarm_motor"] == 1 and right["outcome"] == "correct"
    assert right["onset_s"] == pytest.approx(onset["sim-2-1.csv"])
    assert right["delay_s"] == pytest.approx(right["alarm_t_s"] - right["onset_s"])
    assert right["delay_steps"] == round(right["delay_s"] * 50) and 0 < right["delay_s"] < 1.0
    assert wrong["true_motor"] == 5 and wrong["alarm_motor"] == 2 and wrong["outcome"] == "wrong_motor"
    assert wrong["delay_s"] == pytest.approx(wrong["alarm_t_s"] - onset["sim-2-2.csv"])   # timed, but not counted
    s = rep["summary"]
    assert (s["correct"], s["wrong_motor"], s["true_negatives"], s["missed"], s["false_alarms"]) == (1, 1, 1, 0, 0)
    assert s["median_delay_steps"] == right["delay_steps"]               # the median of correct alarms only
    out2 = tmp_path / "unlabelled.json"
    assert main(["score", "--model", str(DETECTOR), "--out", str(out2), str(folder / "sim-2-1.csv")]) == 0
    (r,) = json.loads(out2.read_text())["flights"]
    assert r["outcome"] == "unlabelled" and r["true_motor"] is None and r["alarm_motor"] == 1


@pytest.mark.parametrize("text, said", [
    ("file,motor\nsim-2-0.csv,0\n", "labels need columns file, fault_motor, fault_onset_s; missing ['fault_motor']"),
    ("file,fault_motor,fault_onset_s\nsim-2-0.csv,zero,\n", "fault_motor must be an integer (0 = healthy, 1..N the "
                                                             "failed motor, -1 unknown), row 2 has 'zero'"),
    ("file,fault_motor,fault_onset_s\nsim-2-0.csv,0,\nsim-2-1.csv,1.5,3\n", "fault_motor must be an integer "
                                                                             "(0 = healthy, 1..N the failed motor, "
                                                                             "-1 unknown), row 3 has '1.5'"),
    ("file,fault_motor,fault_onset_s\nsim-2-1.csv,-3,3\n", "row 2 has '-3'"),
    ("file,fault_motor,fault_onset_s\nsim-2-0.csv,0,\nsim-2-1.csv,1,soon\n",
     "fault_onset_s must be a number or empty, row 3 has 'soon'"),
    ("file,fault_motor,fault_onset_s\nsim-2-1.csv,1,inf\n", "fault_onset_s must be a number or empty, row 2 has 'inf'"),
    ("file,fault_motor,fault_onset_s,fault_severity\nsim-2-1.csv,1,3,most\n",
     "fault_severity must be a number or empty, row 2 has 'most'"),
    ("file,fault_motor,fault_onset_s\nsim-2-0.csv,0,\n,1,3\n", "every row needs a file, row 3 has none"),
    ("file,fault_motor,fault_onset_s\nsim-2-0.csv,0,\nsim-2-0.csv,1,3\n", "more than one row for sim-2-0.csv"),
    ('"file,fault_motor\n', "cannot read labels: "),
    (None, "cannot read labels: "),
], ids=["no fault_motor column", "motor not a number", "motor fractional", "motor negative", "onset not a number",
        "onset infinite", "severity not a number", "row without a file", "a file twice", "not CSV", "missing"])
def test_a_malformed_labels_file_is_refused_naming_it_and_the_problem(unlabelled, tmp_path, capsys, text, said):
    folder, _ = unlabelled
    labels = tmp_path / "labels.csv"
    if text is not None:
        labels.write_text(text)
    out = tmp_path / "report.json"
    line = _refused(capsys, ["score", "--model", str(DETECTOR), "--labels", str(labels), "--out", str(out),
                             str(folder)], out)
    assert line.startswith(f"hexfdi score: error: {labels}: ") and said in line, line
