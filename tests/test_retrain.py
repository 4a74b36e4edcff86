"""`hexfdi retrain` end to end on the tiny-params pipeline repo (a copy of the shared fixture).

New flights arrive in an incoming folder; retrain validates them, moves the good ones into
data/raw/real (tracked by DVC), quarantines the corrupt one with its reason, skips the duplicate,
reruns the real `dvc repro` and the champion gate. Then: an empty incoming folder does nothing;
two retrains started together (one refuses); one killed during `dvc repro` loses no file and the
next run finishes its work.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.ops import retrain as rt

HEXFDI = [sys.executable, "-m", "pipeline.cli"]


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def simulate_incoming(repo, out: Path, seed: int, flights: int) -> list[Path]:
    repo.run(*HEXFDI, "simulate", "--format", "ulog", "--flights", str(flights), "--seed", str(seed),
             "--out", str(out))
    (out / "manifest.csv").unlink()  # the simulator's metadata; labels.csv stays
    return sorted(out.glob("*.ulg"))


def _stage_running(rwlock: Path) -> bool:
    """DVC's rwlock names a stage's outputs being written (a stage is running)."""
    try:
        return bool(json.loads(rwlock.read_text()).get("write"))
    except (OSError, ValueError):
        return False


def retrain(repo, incoming: Path, *flags: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(HEXFDI + ["retrain", "--incoming", str(incoming), *flags], cwd=repo.path, env=repo.env,
                          capture_output=True, text=True, **kw)


@pytest.mark.slow
def test_retrain_adds_quarantines_skips_and_gates(pipeline_repo, tmp_path):
    """One intake, the whole way: a dry run; two retrains started together (one refuses); the
    running one killed during dvc repro (no file lost); the next run finishing its work and the
    gate deciding; then an empty incoming folder."""
    from mlflow.tracking import MlflowClient

    repo = pipeline_repo.copy(tmp_path / "repo")
    real, quarantine = repo.path / "data/raw/real", repo.path / "data/quarantine"
    uri = f"sqlite:///{repo.path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    exp = client.get_experiment_by_name("hexfdi")
    runs0 = len(client.search_runs([exp.experiment_id]))   # the fixture's runs (the e2e test may add one)
    champ0 = str(client.get_model_version_by_alias("hexfdi-detector", "champion").version)
    incoming = tmp_path / "incoming"
    good = simulate_incoming(repo, incoming, seed=71, flights=2)
    (incoming / "corrupt.ulg").write_bytes(good[0].read_bytes()[:300])        # a truncated log
    shutil.copy2(good[1], incoming / "again.ulg")                             # the same content twice
    shutil.copy2(real / "bad_nan.csv", incoming / "seen_before.csv")          # already in data/raw/real
    sent = {p.name: sha(p) for p in incoming.iterdir() if p.suffix in (".ulg", ".csv") and p.name != "labels.csv"}

    dry = retrain(repo, incoming, "--dry-run", timeout=600)
    assert dry.returncode == 0, dry.stdout + dry.stderr
    assert "dry run" in dry.stdout and set(p.name for p in incoming.glob("*.ulg")) == {n for n in sent if n.endswith(".ulg")}
    assert "Running stage" not in dry.stdout + dry.stderr and not (repo.path / "data/retrain/last.json").exists()

    # two retrains at once, the running one killed during dvc repro
    cmd = HEXFDI + ["retrain", "--incoming", str(incoming)]
    a = subprocess.Popen(cmd, cwd=repo.path, env=repo.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True)
    b = subprocess.Popen(cmd, cwd=repo.path, env=repo.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True)
    journal = repo.path / "data/retrain/journal.json"
    rwlock = repo.path / ".dvc/tmp/rwlock"
    deadline = time.time() + 600
    refused = None
    # the kill lands while a stage of `dvc repro` runs: DVC's rwlock names it (the state a kill
    # leaves that wedged later runs), whatever the machine's speed
    while time.time() < deadline:
        for p in (a, b):
            if refused is None and p.poll() is not None:
                refused = p
        if journal.exists() and json.loads(journal.read_text()).get("phase") == "reproducing" \
                and _stage_running(rwlock):
            break
        time.sleep(0.05)
    else:
        pytest.fail("no retrain reached a stage of dvc repro")
    runner = b if refused is a else a
    if refused is None:  # the refusing one may not have ended yet
        refused = b if runner is a else a
    assert refused.wait(timeout=120) == rt.EXIT_LOCKED
    assert "another retrain is running" in refused.stdout.read()
    os.killpg(runner.pid, signal.SIGKILL)
    runner.wait(timeout=60)
    runner.stdout.close()
    refused.stdout.close()
    # nothing lost: each file is still incoming, or fully in data/raw/real or the quarantine
    here = {sha(p) for f in (incoming, real, quarantine) if f.exists() for p in f.rglob("*") if p.is_file()}
    assert set(sent.values()) <= here
    assert json.loads(journal.read_text())["phase"] == "reproducing"

    # the next run finishes the interrupted one; the gate decides
    proc = retrain(repo, incoming, timeout=900)
    out = proc.stdout + proc.stderr
    assert proc.returncode in (rt.EXIT_PROMOTED, rt.EXIT_NOT_PROMOTED), out
    assert "finishing the interrupted run" in proc.stderr and "recovered" in proc.stdout
    assert "Running stage 'track'" in out and not journal.exists()
    summary = json.loads((repo.path / "data/retrain/last.json").read_text())
    # the good flights are in data/raw/real, their labels merged, the folder tracked by DVC
    assert sorted(Path(x["file"]).name for x in summary["added"]) == sorted(p.name for p in good)
    for p in good:
        assert sha(real / p.name) == sent[p.name]
    labels = (real / "labels.csv").read_text()
    assert all(p.name in labels for p in good)
    assert (repo.path / "data/raw/real.dvc").exists() and (repo.path / "data/quarantine.dvc").exists()
    # the corrupt log is quarantined with its reason; the duplicates are skipped, kept beside it
    (q,) = summary["quarantined"]
    assert Path(q["file"]).name == "corrupt.ulg" and Path(q["file"]).exists()
    reason = json.loads(Path(q["file"] + ".reason.json").read_text())
    assert reason["kind"] == "quarantine" and "ingest" in reason["reason"]
    dups = {Path(d["file"]).name: d["reason"] for d in summary["duplicates"]}
    assert set(dups) == {"again.ulg", "seen_before.csv"}                    # the labelled copy was added
    assert "duplicate of data/raw/real/bad_nan.csv" in dups["seen_before.csv"]
    assert not [p for p in incoming.iterdir() if p.suffix in (".ulg", ".csv")]   # nothing left, nothing lost
    # a new MLflow run and model version; the champion alias follows the gate
    assert len(client.search_runs([exp.experiment_id])) == runs0 + 1
    new_version = json.loads((repo.path / "reports/mlflow.json").read_text())["model_version"]
    v2 = client.get_model_version("hexfdi-detector", new_version)
    assert v2.tags["gate.champion_version"] == champ0
    for key in ("gate.challenger_balanced_accuracy", "gate.champion_balanced_accuracy", "gate.reason",
                "gate.challenger_false_alarms_per_hour", "gate.margin", "gate.test_windows"):
        assert key in v2.tags, key
    promoted = v2.tags["gate.promoted"] == "true"
    assert summary["promoted"] is promoted
    assert proc.returncode == (rt.EXIT_PROMOTED if promoted else rt.EXIT_NOT_PROMOTED)
    champ = str(client.get_model_version_by_alias("hexfdi-detector", "champion").version)
    assert champ == (new_version if promoted else champ0)
    assert "PROMOTED" in proc.stdout or "not promoted" in proc.stdout

    # an empty incoming folder: nothing to do, and it says so
    again = retrain(repo, incoming, timeout=300)
    assert again.returncode == rt.EXIT_NOTHING_NEW, again.stdout + again.stderr
    assert "nothing new" in again.stdout
    assert len(client.search_runs([exp.experiment_id])) == runs0 + 1


def test_move_file_finishes_an_interrupted_cross_device_move(tmp_path):
    src, dst = tmp_path / "in" / "a.ulg", tmp_path / "real" / "a.ulg"
    src.parent.mkdir()
    src.write_bytes(b"log" * 100)
    digest = sha(src)
    dst.parent.mkdir()
    shutil.copy2(src, dst)                       # killed after the copy, before the unlink
    rt.move_file(src, dst, digest)
    assert not src.exists() and sha(dst) == digest
    rt.move_file(src, dst, digest)               # already done: nothing to do
    with pytest.raises(rt.HexfdiError, match="vanished"):
        rt.move_file(tmp_path / "in" / "b.ulg", tmp_path / "real" / "b.ulg", digest)


def test_lock_refuses_a_second_holder(tmp_path):
    path = tmp_path / "retrain.lock"
    with rt.Lock(path):
        with pytest.raises(rt.RetrainLocked, match=f"pid {os.getpid()}"):
            with rt.Lock(path):
                pass
    with rt.Lock(path):  # released
        pass


def test_merge_labels_replaces_rows_of_the_same_file(tmp_path):
    labels = tmp_path / "labels.csv"
    labels.write_text("file,fault_motor,fault_onset_s,fault_severity\na.ulg,0,,\nb.ulg,2,3.5,0\n")
    rt.merge_labels(labels, [{"file": "b.ulg", "fault_motor": 3, "fault_onset_s": 4.0, "fault_severity": 0.0},
                             {"file": "c.ulg", "fault_motor": 0}])
    text = labels.read_text().splitlines()
    assert text[0] == "file,fault_motor,fault_onset_s,fault_severity"
    assert text[1].startswith("a.ulg,0") and any(r.startswith("b.ulg,3,4.0") for r in text)
    assert any(r.startswith("c.ulg,0") for r in text) and len(text) == 4


def test_missing_incoming_folder_is_a_clear_error(tmp_path):
    (tmp_path / "params.yaml").write_text("ingest: {real_dir: data/raw/real}\n")
    with pytest.raises(rt.HexfdiError, match="no such folder"):
        rt.retrain(tmp_path / "nope", repo=tmp_path)
