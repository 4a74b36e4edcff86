"""`hexfdi retrain` against what a killed or concurrent DVC leaves behind, and the promises that no
file is lost or ignored: on a small real git + DVC repository (no pipeline, a one-line stage).

Each wedged state is placed by the test, so nothing depends on when a kill lands: an empty
`.dvc/tmp/rwlock`, a truncated one, one naming a process that has ended, one naming a live DVC
process (respected), a held `.dvc/tmp/lock`; a DVC command that fails (its own message shown, the
git index put back); two bad files of one name; an interrupted run and a new incoming folder.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.ops import retrain as rt
from pipeline.sources.table import SIGNALS

ROOT = Path(__file__).resolve().parents[1]
BIN = str(Path(sys.executable).parent)


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True, text=True).stdout


def _csv_flight(path: Path, n: int = 300, seed: int = 0) -> None:
    """A valid 6 s, 50 Hz CSV flight of small random rates (rad/s)."""
    rng = np.random.default_rng(seed)
    df = pd.DataFrame({"t": np.arange(n) / 50.0, **{c: rng.normal(0, 0.05, n) for c in SIGNALS}})
    df.to_csv(path, index=False)


@pytest.fixture
def repo(tmp_path, monkeypatch) -> Path:
    """A git + DVC repository with the project's params, a git-tracked data/raw/real (README and
    an empty labels.csv, as in a fresh clone) and a one-stage pipeline that reads it."""
    monkeypatch.setenv("PATH", f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    r = tmp_path / "repo"
    (r / "data/raw/real").mkdir(parents=True)
    shutil.copy2(ROOT / "params.yaml", r / "params.yaml")
    (r / "data/raw/real/README.md").write_text("real flights\n")
    (r / "data/raw/real/labels.csv").write_text("file,fault_motor,fault_onset_s,fault_severity\n")
    (r / "dvc.yaml").write_text(yaml.safe_dump({"stages": {"count": {
        "cmd": "python -c \"import os; print(len(os.listdir('data/raw/real')))\" > count.txt",
        "deps": ["data/raw/real"], "outs": [{"count.txt": {"cache": False}}]}}}))
    _git(r, "init", "-q")
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=r, check=True)
    _git(r, "add", "-A")
    _git(r, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    return r


def _incoming(tmp_path: Path, name: str = "incoming", good: int = 0, bad: int = 1, seed: int = 0) -> Path:
    """An incoming folder of ``good`` valid CSV flights and ``bad`` truncated logs."""
    d = tmp_path / name
    d.mkdir()
    for i in range(good):
        _csv_flight(d / f"good{seed}_{i}.csv", seed=seed * 100 + i)
    for i in range(bad):
        (d / f"bad{seed}_{i}.ulg").write_bytes(b"ULog\x01\x12\x35" + bytes([seed, i]) + b"truncated")
    return d


def _rwlock(repo: Path) -> Path:
    p = repo / ".dvc/tmp/rwlock"
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def _index(repo: Path) -> str:
    return _git(repo, "diff", "--cached", "--name-status")


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()  # reaped: the pid names no process
    return proc.pid


RWLOCKS = {
    "empty": lambda: "",
    "truncated": lambda: '{"write": {"data/raw/real": {"pid": 12',
    "dead_pid": lambda: json.dumps({"write": {"data/raw/real": {"pid": _dead_pid(), "cmd": "dvc repro"}}}),
}


@pytest.mark.parametrize("kind", sorted(RWLOCKS))
def test_a_stale_rwlock_is_moved_aside_and_named(repo, tmp_path, kind):
    text = RWLOCKS[kind]()
    _rwlock(repo).write_text(text)
    code, summary = rt.retrain(_incoming(tmp_path, good=1, bad=1), repo=repo)
    assert code == rt.EXIT_NOT_PROMOTED, summary["message"]     # trained (this pipeline has no gate)
    assert (repo / "count.txt").exists() and (repo / "data/raw/real.dvc").exists()
    (moved,) = summary["stale_locks"]
    assert moved["file"] == ".dvc/tmp/rwlock"
    kept = repo / moved["moved_to"]
    assert kept.parent == repo / "data/retrain/stale-locks" / summary["run_id"] and kept.read_text() == text
    assert {"empty": "empty", "truncated": "corrupt", "dead_pid": "no longer run"}[kind] in moved["reason"]
    assert json.loads((repo / "data/retrain/last.json").read_text())["stale_locks"] == [moved]
    assert "stale lock .dvc/tmp/rwlock" in rt.format_summary(summary)


def test_a_live_dvc_process_is_respected_then_the_run_is_finished(repo, tmp_path):
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)", "dvc", "repro"])
    try:
        text = json.dumps({"write": {"data/raw/real": {"pid": live.pid, "cmd": "dvc repro"}}})
        _rwlock(repo).write_text(text)
        before = _index(repo)
        incoming = _incoming(tmp_path, good=1, bad=0)
        code, summary = rt.retrain(incoming, repo=repo)
        assert code == rt.EXIT_DVC_BUSY
        assert f"pid {live.pid} (dvc repro)" in summary["message"] and "did not run DVC" in summary["message"]
        assert _rwlock(repo).read_text() == text and _index(repo) == before          # nothing of DVC touched
        assert json.loads((repo / "data/retrain/journal.json").read_text())["phase"] == "moved"
        assert json.loads((repo / "data/retrain/last.json").read_text())["exit_code"] == rt.EXIT_DVC_BUSY
    finally:
        live.kill()
        live.wait()
    # the process has ended: the next retrain finishes the run (its entry is now stale)
    code, summary = rt.retrain(incoming, repo=repo)
    assert code == rt.EXIT_NOT_PROMOTED and summary["recovered"], summary["message"]
    assert [Path(a["file"]).name for a in summary["added"]] == ["good0_0.csv"]
    assert "no longer run" in summary["stale_locks"][0]["reason"]


@pytest.mark.parametrize("name", ["lock", "rwlock.lock"])
def test_a_held_dvc_lock_is_respected(repo, name):
    """DVC holds .dvc/tmp/lock for a whole command and rwlock.lock while it edits the rwlock."""
    lock = repo / ".dvc/tmp" / name
    lock.parent.mkdir(parents=True, exist_ok=True)
    _rwlock(repo).write_text("")                                   # stale, but not to be touched while held
    with open(lock, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(rt.DvcBusy, match=rf"\.dvc/tmp/{name} is held"):
            rt.clear_stale_dvc_locks(repo, repo / "aside")
        assert _rwlock(repo).exists() and not (repo / "aside").exists()
    (moved,) = rt.clear_stale_dvc_locks(repo, repo / "aside")      # released: the rwlock goes aside
    assert moved["file"] == ".dvc/tmp/rwlock"
    assert lock.exists()                                           # DVC's idle lock file stays


def test_a_reused_pid_is_not_a_dvc_process(repo):
    other = subprocess.Popen(["sleep", "60"])
    try:
        _rwlock(repo).write_text(json.dumps({"read": {"data/raw/real": [{"pid": other.pid, "cmd": "dvc repro"}]}}))
        (moved,) = rt.clear_stale_dvc_locks(repo, repo / "aside")
        assert "no longer run" in moved["reason"] and not _rwlock(repo).exists()
    finally:
        other.kill()
        other.wait()
    _rwlock(repo).write_text('{"read": {}, "write": {}}')     # what DVC leaves after a clean run: kept
    assert rt.clear_stale_dvc_locks(repo, repo / "aside") == [] and _rwlock(repo).exists()


def test_a_failed_dvc_add_shows_its_message_and_restores_the_index(repo, tmp_path):
    config = repo / ".dvc/config"
    good_config = config.read_text()
    config.write_text("[core\nthis is not a DVC config\n")
    before = _index(repo)
    incoming = _incoming(tmp_path, good=1, bad=0)
    code, summary = rt.retrain(incoming, repo=repo)
    assert code == rt.EXIT_FAILED
    msg = summary["message"]
    assert msg.startswith("dvc add data/raw/real failed (exit ") and "it said:" in msg
    assert "config" in msg.split("it said:")[1].lower()           # DVC's own reason, not just "failed"
    assert _index(repo) == before                                   # README and labels.csv not staged as deleted
    assert _git(repo, "ls-files", "data/raw/real").split() == ["data/raw/real/README.md", "data/raw/real/labels.csv"]
    config.write_text(good_config)
    code, summary = rt.retrain(incoming, repo=repo)                 # fixed: the next run finishes it
    assert code == rt.EXIT_NOT_PROMOTED and summary["recovered"], summary["message"]


def test_two_bad_files_of_one_name_both_survive(repo, tmp_path):
    incoming = tmp_path / "incoming"
    for sub, junk in (("a", b"one"), ("b", b"two")):
        (incoming / sub).mkdir(parents=True)
        (incoming / sub / "x.csv").write_bytes(b"t,roll_rate\n" + junk)
    fixed = lambda: datetime(2026, 1, 2, 3, 4, 5, tzinfo=timezone.utc)   # noqa: E731 - both runs get one run id
    code, s1 = rt.retrain(incoming, repo=repo, now=fixed)
    assert code == rt.EXIT_NOTHING_NEW
    (incoming / "c").mkdir()
    (incoming / "c" / "x.csv").write_bytes(b"t,roll_rate\nthree")          # the same name, later, same run id
    code, s2 = rt.retrain(incoming, repo=repo, now=fixed)
    assert s1["run_id"] == s2["run_id"]
    kept = [Path(q["file"]) for q in s1["quarantined"] + s2["quarantined"]]
    assert len(kept) == 3 and len(set(kept)) == 3 and all(k.parent == kept[0].parent for k in kept)
    assert sorted(k.read_bytes() for k in kept) == sorted(b"t,roll_rate\n" + j for j in (b"one", b"two", b"three"))
    for k in kept:
        reason = json.loads(Path(f"{k}.reason.json").read_text())
        assert Path(reason["file"]).name == "x.csv" and Path(reason["file"]).parent.name in "abc"
    assert sorted(Path(json.loads(Path(f"{k}.reason.json").read_text())["file"]).parent.name for k in kept) == \
        ["a", "b", "c"]


def test_move_file_never_overwrites(tmp_path):
    src, dst = tmp_path / "a.csv", tmp_path / "q" / "a.csv"
    dst.parent.mkdir()
    src.write_text("new")
    dst.write_text("old")
    with pytest.raises(rt.HexfdiError, match="never overwritten"):
        rt.move_file(src, dst, rt.sha256_file(src))
    assert src.read_text() == "new" and dst.read_text() == "old"
    taken = {"a.csv"}
    assert rt.unique_name("a.csv", taken, "0123456789") == "a-01234567.csv"
    assert rt.unique_name("a.csv", taken, "0123456789") == "a-01234567-2.csv"
    assert taken == {"a.csv", "a-01234567.csv", "a-01234567-2.csv"}


def _failing_repro(cmd, cwd):
    if cmd[-1] == "repro":
        return rt.CommandResult(1, "ERROR: the stage failed\n")
    return rt.run_command(cmd, cwd)


def test_an_interrupted_run_is_finished_then_the_new_folder_is_taken(repo, tmp_path):
    first = _incoming(tmp_path, "first", good=1, bad=0, seed=1)
    code, s = rt.retrain(first, repo=repo, run=_failing_repro)
    assert code == rt.EXIT_FAILED and "ERROR: the stage failed" in s["message"]
    assert (repo / "data/retrain/journal.json").exists()
    second = _incoming(tmp_path, "second", good=1, bad=1, seed=2)
    code, s = rt.retrain(second, repo=repo)
    assert code == rt.EXIT_NOT_PROMOTED, s["message"]
    old = s["recovered_run"]
    assert old["recovered"] and [Path(a["file"]).name for a in old["added"]] == ["good1_0.csv"]
    assert [Path(a["file"]).name for a in s["added"]] == ["good2_0.csv"]
    assert [Path(q["from"]).name for q in s["quarantined"]] == ["bad2_0.ulg"]
    assert not list(second.iterdir()) and not (repo / "data/retrain/journal.json").exists()
    text = rt.format_summary(s)
    assert text.index(old["run_id"]) < text.index(s["run_id"])


def test_a_new_folder_waits_while_the_interrupted_run_cannot_finish(repo, tmp_path):
    first = _incoming(tmp_path, "first", good=1, bad=0, seed=1)
    code, _ = rt.retrain(first, repo=repo, run=_failing_repro)
    assert code == rt.EXIT_FAILED
    second = _incoming(tmp_path, "second", good=0, bad=1, seed=2)
    code, s = rt.retrain(second, repo=repo, run=_failing_repro)
    assert code == rt.EXIT_FAILED and s["incoming_not_taken"] == str(second.resolve())
    assert f"{second.resolve()} was not taken in" in s["message"]
    assert [p.name for p in second.iterdir()] == ["bad2_0.ulg"]           # untouched
