"""``hexfdi retrain``: take new flight logs in, retrain with ``dvc repro``, let the gate decide.

One run, in order (each step is recorded in a journal so that a crash or kill is finished by the
next run instead of leaving files half-moved):

1. **Lock** ``data/retrain/retrain.lock`` (``flock``; the kernel releases it when the process dies).
   A second run while one holds it says so and exits with :data:`EXIT_LOCKED`.
2. **Recover** an unfinished run from ``data/retrain/journal.json``: complete its moves, then go on
   from the step it reached (``dvc add``, ``dvc repro``, summary).
3. **Plan**: every ``.ulg`` / ``.csv`` under the incoming folder (``labels.csv`` rows there give the
   labels) is hashed (sha256) and checked: a file whose content is already in the real-flight folder
   (or earlier in this batch) is a *duplicate*; the others are ingested and run through the
   pipeline's Great Expectations suite (:func:`pipeline.validation.validate_flights`) -- a file with
   at least one valid flight is *added*, the rest are *quarantined* with their reasons.
4. **Move** (journal written first): added files into ``data/raw/real/`` (a name already taken
   there gets the content hash appended), their label rows merged into its ``labels.csv``;
   quarantined files and duplicates into ``data/quarantine/<run id>/`` each with a
   ``<name>.reason.json``. Files are moved (rename, or copy + fsync + rename + unlink across file
   systems), never deleted; the incoming labels.csv is kept in the quarantine folder of the run.
5. ``dvc add`` the real-flight folder (and the quarantine), then ``dvc repro``: the pipeline
   retrains and its track stage applies the champion gate (:func:`pipeline.tracking.champion_gate`).
6. **Summary** (printed, ``data/retrain/last.json`` and ``data/retrain/history/<run id>.json``):
   flights added, quarantined, duplicates, metrics before and after, promoted or not and why.

Exit codes: :data:`EXIT_PROMOTED` 0, :data:`EXIT_FAILED` 1, :data:`EXIT_USAGE` 2,
:data:`EXIT_NOTHING_NEW` 3, :data:`EXIT_NOT_PROMOTED` 4, :data:`EXIT_LOCKED` 5.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import pandas as pd

from pipeline.errors import HexfdiError

EXIT_PROMOTED, EXIT_FAILED, EXIT_USAGE, EXIT_NOTHING_NEW, EXIT_NOT_PROMOTED, EXIT_LOCKED = 0, 1, 2, 3, 4, 5
FLIGHT_SUFFIXES = (".ulg", ".csv")
LABELS = "labels.csv"
METADATA_FILES = {"labels.csv", "manifest.csv"}   # the simulator's metadata, not flights
LABEL_COLUMNS = ["file", "fault_motor", "fault_onset_s", "fault_severity"]


class RetrainLocked(HexfdiError):
    """Another retrain holds the lock."""


# ------------------------------------------------------------------------------------- files
def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, text: str) -> None:
    """Write a text file so that a reader (or a crash) sees the old or the new content, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def move_file(src: Path, dst: Path, sha256: str) -> None:
    """Move ``src`` to ``dst`` without a moment where the content exists in neither place: a rename
    on one file system; across file systems a copy to a temporary name, fsync, rename, then unlink
    of the source. Idempotent: a move that a crash interrupted is completed by calling it again."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not src.exists():
        if dst.exists() and sha256_file(dst) == sha256:
            return  # done before the crash
        raise HexfdiError(f"{src}: vanished before it reached {dst} (content {sha256[:12]})")
    if dst.exists() and sha256_file(dst) == sha256:
        os.unlink(src)  # the copy completed; only the source's unlink was left
        return
    try:
        os.rename(src, dst)
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
        tmp = dst.with_name(f".{dst.name}.partial")
        shutil.copy2(src, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        if sha256_file(tmp) != sha256:
            raise HexfdiError(f"{src}: copy to {dst} does not match its hash")
        os.replace(tmp, dst)
        _fsync_dir(dst.parent)
        os.unlink(src)
    _fsync_dir(dst.parent)


# -------------------------------------------------------------------------------------- lock
class Lock:
    """``flock`` on a file holding the owner's pid; released by the kernel if the process dies."""

    def __init__(self, path: Path):
        self.path = path
        self.fh = None

    def __enter__(self) -> "Lock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            owner = fh.read().strip() or "unknown"
            fh.close()
            raise RetrainLocked(f"another retrain is running (pid {owner}, lock {self.path}); not starting")
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        self.fh = fh
        return self

    def __exit__(self, *exc) -> None:
        if self.fh is not None:
            self.fh.seek(0)
            self.fh.truncate()
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
            self.fh.close()
            self.fh = None


# ---------------------------------------------------------------------------------- planning
@dataclass
class Item:
    """One incoming file and what happens to it. kind: add, quarantine or duplicate."""

    src: str
    dst: str
    sha256: str
    kind: str
    reason: str = ""
    flights: list[str] = field(default_factory=list)
    label: dict | None = None

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("src", "dst", "sha256", "kind", "reason", "flights", "label")}


@dataclass
class Layout:
    """Where a retrain reads and writes, relative to the repository root."""

    repo: Path
    real_dir: Path
    quarantine_root: Path
    state_dir: Path

    @classmethod
    def of(cls, repo: Path, params: dict) -> "Layout":
        real = (params.get("ingest") or {}).get("real_dir", "data/raw/real")
        r = params.get("retrain") or {}
        return cls(repo, repo / real, repo / r.get("quarantine_dir", "data/quarantine"),
                   repo / r.get("state_dir", "data/retrain"))

    @property
    def journal(self) -> Path:
        return self.state_dir / "journal.json"

    @property
    def lock(self) -> Path:
        return self.state_dir / "retrain.lock"


def incoming_files(incoming: Path) -> tuple[list[Path], Path | None, list[Path]]:
    """(flight files, labels.csv or None, other files) under ``incoming``, sorted; hidden files and
    folders are skipped."""
    flights, other, labels = [], [], None
    for p in sorted(incoming.rglob("*")):
        rel = p.relative_to(incoming)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        if rel == Path(LABELS):
            labels = p
        elif p.suffix.lower() in FLIGHT_SUFFIXES and p.name not in METADATA_FILES:
            flights.append(p)
        else:
            other.append(p)
    return flights, labels, other


def _known_hashes(real_dir: Path) -> dict[str, Path]:
    known = {}
    if real_dir.is_dir():
        for p in sorted(real_dir.rglob("*")):
            if p.is_file() and p.suffix.lower() in FLIGHT_SUFFIXES and p.name not in METADATA_FILES:
                known.setdefault(sha256_file(p), p)
    return known


def check_file(path: Path, label_rows: pd.DataFrame | None, params: dict) -> tuple[list[str], str]:
    """Ingest one file and run the validation suite: (valid flight ids, reason when there are none)."""
    from pipeline.ingest import ingest_paths
    from pipeline.validation import ValidationConfig, validate_flights

    res = ingest_paths([path], params.get("ingest"), label_rows)
    if len(res.meta) == 0:
        reasons = "; ".join(q["reason"] for q in res.quarantine) or "no flight could be read"
        return [], f"ingest: {reasons}"
    result = validate_flights(res.table, res.meta, ValidationConfig.from_params(params.get("validate")))
    if not result.valid_ids:
        return [], "validation: " + " | ".join(f"{q['flight_id']}: {q['reason']}" for q in result.quarantine)
    return list(result.valid_ids), ""


def plan(incoming: Path, layout: Layout, params: dict, run_id: str) -> tuple[list[Item], list[str]]:
    """What to do with every incoming file (nothing moves yet). Returns (items, notes)."""
    from pipeline.sources.csv_flights import read_labels

    files, labels_path, other = incoming_files(incoming)
    notes = [f"{p}: not a flight log (.ulg / .csv), left in place" for p in other]
    labels = None
    if labels_path is not None:
        try:
            labels = read_labels(labels_path)
        except ValueError as exc:
            notes.append(f"{labels_path}: {exc}; the files are checked without labels")
    rows = {} if labels is None else {Path(str(r["file"])).name: r for r in labels.to_dict("records")}
    known = _known_hashes(layout.real_dir)
    taken = {p.name for p in layout.real_dir.glob("*")} if layout.real_dir.is_dir() else set()
    qdir = layout.quarantine_root / run_id
    items: list[Item] = []
    # of two files with the same content, the one with a label row is the one added
    for p in sorted(files, key=lambda f: (f.name not in rows, str(f))):
        digest = sha256_file(p)
        row = rows.get(p.name)
        label = None if row is None else {k: row.get(k) for k in LABEL_COLUMNS if k in row}
        if digest in known:
            items.append(Item(str(p), str(qdir / p.name), digest, "duplicate",
                              f"duplicate of {known[digest].relative_to(layout.repo)} (sha256 {digest[:12]})",
                              label=label))
            continue
        one = None if labels is None else labels[labels["file"].map(lambda f: Path(str(f)).name) == p.name]
        valid, reason = check_file(p, one, params)
        if not valid:
            items.append(Item(str(p), str(qdir / p.name), digest, "quarantine", reason, label=label))
            continue
        name = p.name if p.name not in taken else f"{p.stem}-{digest[:8]}{p.suffix}"
        taken.add(name)
        known[digest] = layout.real_dir / name
        if label is not None:
            label = {**label, "file": name}
        items.append(Item(str(p), str(layout.real_dir / name), digest, "add", flights=valid, label=label))
    return items, notes


# ------------------------------------------------------------------------------------- apply
def merge_labels(labels_csv: Path, rows: list[dict]) -> None:
    """Add or replace (by file name) rows of the real-flight labels.csv, atomically."""
    if not rows:
        return
    old = pd.read_csv(labels_csv) if labels_csv.exists() and labels_csv.stat().st_size else \
        pd.DataFrame(columns=LABEL_COLUMNS)
    new = pd.DataFrame(rows)
    for c in LABEL_COLUMNS:
        for df in (old, new):
            if c not in df.columns:
                df[c] = pd.NA
    merged = pd.concat([old[~old["file"].astype(str).isin(new["file"].astype(str))], new[old.columns]],
                       ignore_index=True)
    write_atomic(labels_csv, merged.to_csv(index=False))


def apply_moves(journal: dict, layout: Layout) -> None:
    """Carry out (or finish) the journal's moves, reason files and label merge. Idempotent."""
    for it in journal["items"]:
        src, dst = Path(it["src"]), Path(it["dst"])
        move_file(src, dst, it["sha256"])
        if it["kind"] != "add":
            write_atomic(dst.with_name(dst.name + ".reason.json"),
                         json.dumps({"file": it["src"], "kind": it["kind"], "reason": it["reason"],
                                     "sha256": it["sha256"], "label": it["label"], "run_id": journal["run_id"]},
                                    indent=2, default=str) + "\n")
    merge_labels(layout.real_dir / LABELS, [it["label"] for it in journal["items"]
                                            if it["kind"] == "add" and it["label"] is not None])
    lab = journal.get("incoming_labels")
    if lab:
        move_file(Path(lab["src"]), Path(lab["dst"]), lab["sha256"])


def save_journal(layout: Layout, journal: dict) -> None:
    write_atomic(layout.journal, json.dumps(journal, indent=2, default=str) + "\n")


# ------------------------------------------------------------------------------------- tools
Runner = Callable[[list[str], Path], int]


def run_command(cmd: list[str], cwd: Path) -> int:
    """Run a command with the output passed through; its exit status."""
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    env = dict(os.environ)
    # the stages' `python` must be this interpreter (cron and systemd start with a bare PATH)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return subprocess.call(cmd, cwd=cwd, env=env)


def _dvc(*args: str) -> list[str]:
    return [sys.executable, "-m", "dvc", *args]


def git_tracked(repo: Path, path: Path) -> bool:
    r = subprocess.run(["git", "ls-files", "--error-unmatch", str(path.relative_to(repo))], cwd=repo,
                       capture_output=True)
    return r.returncode == 0


def dvc_add(repo: Path, path: Path, run: Runner) -> None:
    """``dvc add`` a folder; a folder git tracks so far is handed over to DVC first."""
    if not path.exists():
        return
    rel = str(path.relative_to(repo))
    if (repo / ".git").exists() and git_tracked(repo, path):
        if run(["git", "rm", "-r", "--cached", "-q", rel], repo) != 0:
            raise HexfdiError(f"git rm --cached {rel} failed")
    if run(_dvc("add", "-q", rel), repo) != 0:
        raise HexfdiError(f"dvc add {rel} failed")


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _snapshot(repo: Path) -> dict:
    """Metrics and gate outcome of the pipeline's last run (reports/)."""
    m = _read(repo / "reports/metrics.json") or {}
    t = _read(repo / "reports/mlflow.json") or {}
    det = m.get("lstm_rf", {}) if isinstance(m, dict) else {}
    rule = det.get("alarm_rule") or {} if isinstance(det, dict) else {}
    return {"balanced_accuracy": det.get("balanced_accuracy"), "f1": det.get("f1"),
            "false_alarms_per_hour": rule.get("false_alarms_per_hour"),
            "detection_delay_steps_median": rule.get("detection_delay_steps_median"),
            "model_version": t.get("model_version"), "champion_version": t.get("champion_version"),
            "run_id": t.get("run_id")}


# -------------------------------------------------------------------------------------- main
def retrain(incoming: str | os.PathLike, repo: str | os.PathLike | None = None, dry_run: bool = False,
            run: Runner = run_command, now: Callable[[], datetime] | None = None) -> tuple[int, dict]:
    """The whole retrain (see the module docstring). Returns (exit code, summary)."""
    from pipeline.params import load_params, repo_root

    repo = Path(repo).resolve() if repo else repo_root()
    params = load_params(repo / "params.yaml")
    layout = Layout.of(repo, params)
    incoming = Path(incoming).resolve()
    if not incoming.is_dir():
        raise HexfdiError(f"--incoming {incoming}: no such folder")
    with Lock(layout.lock):
        journal = _read(layout.journal)
        recovered = journal is not None
        if journal is None:
            stamp = (now or (lambda: datetime.now(timezone.utc)))().strftime("%Y%m%dT%H%M%S%fZ")
            items, notes = plan(incoming, layout, params, stamp)
            journal = {"run_id": stamp, "incoming": str(incoming), "phase": "planned",
                       "items": [it.to_dict() for it in items], "notes": notes, "before": _snapshot(repo),
                       "started": time.time()}
            _, labels_path, _ = incoming_files(incoming)
            if labels_path is not None and items:
                journal["incoming_labels"] = {"src": str(labels_path), "sha256": sha256_file(labels_path),
                                              "dst": str(layout.quarantine_root / stamp / "incoming-labels.csv")}
            if dry_run:
                return _finish(layout, journal, "dry run: nothing moved", dry_run=True)
            if not items:
                return _finish(layout, journal, f"nothing new in {incoming}", keep_history=False)
            save_journal(layout, journal)
        elif dry_run:
            return EXIT_FAILED, {"error": f"an unfinished retrain ({journal['run_id']}) is recorded in "
                                          f"{layout.journal}; run without --dry-run to finish it"}
        else:
            print(f"retrain: finishing the interrupted run {journal['run_id']} (phase {journal['phase']})",
                  file=sys.stderr)
        journal["recovered"] = recovered
        if journal["phase"] == "planned":
            apply_moves(journal, layout)
            journal["phase"] = "moved"
            save_journal(layout, journal)
        added = [it for it in journal["items"] if it["kind"] == "add"]
        if not added:
            dvc_add(repo, layout.quarantine_root, run)
            journal["phase"] = "done"
            return _finish(layout, journal, "no new valid flight: nothing to retrain on")
        if journal["phase"] == "moved":
            dvc_add(repo, layout.real_dir, run)
            dvc_add(repo, layout.quarantine_root, run)
            journal["phase"] = "added"
            save_journal(layout, journal)
        if journal["phase"] in ("added", "reproducing"):
            journal["phase"] = "reproducing"
            save_journal(layout, journal)
            code = run(_dvc("repro"), repo)
            if code != 0:
                journal["phase"] = "added"  # the next run repeats dvc repro
                save_journal(layout, journal)
                summary = _summary(layout, journal, f"dvc repro failed (exit {code}); the flights are added, "
                                                    f"the next retrain runs dvc repro again")
                _write_summary(layout, summary)
                return EXIT_FAILED, summary
            journal["phase"] = "reproduced"
            save_journal(layout, journal)
        journal["phase"] = "done"
        return _finish(layout, journal, "")


def _summary(layout: Layout, journal: dict, message: str) -> dict:
    items = journal["items"]
    after = _snapshot(layout.repo) if journal.get("phase") == "done" and any(
        it["kind"] == "add" for it in items) else None
    gate = _read(layout.repo / "reports/mlflow.json") if after else None
    return {"run_id": journal["run_id"], "incoming": journal["incoming"], "phase": journal["phase"],
            "recovered": bool(journal.get("recovered")), "message": message,
            "added": [{"file": it["dst"], "from": it["src"], "flights": it["flights"]}
                      for it in items if it["kind"] == "add"],
            "quarantined": [{"file": it["dst"], "from": it["src"], "reason": it["reason"]}
                            for it in items if it["kind"] == "quarantine"],
            "duplicates": [{"file": it["dst"], "from": it["src"], "reason": it["reason"]}
                           for it in items if it["kind"] == "duplicate"],
            "notes": journal.get("notes", []), "before": journal.get("before"), "after": after,
            "promoted": None if gate is None else bool(gate.get("promoted")),
            "gate_reason": None if gate is None else gate.get("reason"),
            "challenger": None if gate is None else gate.get("challenger"),
            "champion": None if gate is None else gate.get("champion")}


def _write_summary(layout: Layout, summary: dict) -> None:
    text = json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n"
    write_atomic(layout.state_dir / "history" / f"{summary['run_id']}.json", text)
    write_atomic(layout.state_dir / "last.json", text)


def _finish(layout: Layout, journal: dict, message: str, dry_run: bool = False,
            keep_history: bool = True) -> tuple[int, dict]:
    summary = _summary(layout, journal, message)
    summary["dry_run"] = dry_run
    added = bool(summary["added"])
    if dry_run:
        code = EXIT_PROMOTED if added else EXIT_NOTHING_NEW
    elif not added:
        code = EXIT_NOTHING_NEW
    else:
        code = EXIT_PROMOTED if summary["promoted"] else EXIT_NOT_PROMOTED
    summary["exit_code"] = code
    if not dry_run:
        if keep_history:
            _write_summary(layout, summary)
        if layout.journal.exists():
            os.unlink(layout.journal)  # the run is complete; its record is the history file
    return code, summary


def format_summary(s: dict) -> str:
    """The summary as a few lines for people."""
    if "error" in s:
        return f"retrain: {s['error']}"
    lines = [f"retrain {s['run_id']}{' (dry run)' if s.get('dry_run') else ''}"
             f"{' (recovered an interrupted run)' if s.get('recovered') else ''}: {len(s['added'])} added, "
             f"{len(s['quarantined'])} quarantined, {len(s['duplicates'])} duplicates"]
    for key, verb in (("added", "add"), ("quarantined", "quarantine"), ("duplicates", "duplicate")):
        for it in s[key]:
            extra = f" ({len(it['flights'])} flights)" if key == "added" else f": {it['reason']}"
            lines.append(f"  {verb:10s} {it['from']} -> {it['file']}{extra}")
    lines += [f"  note       {n}" for n in s.get("notes", [])]
    if s.get("message"):
        lines.append(f"  {s['message']}")
    b, a = s.get("before") or {}, s.get("after")
    if a:
        def f(x):
            return "n/a" if x is None else f"{x:.4f}" if isinstance(x, float) else str(x)
        lines.append(f"  balanced accuracy (own test set): before {f(b.get('balanced_accuracy'))}, "
                     f"after {f(a.get('balanced_accuracy'))}; false alarms/h before "
                     f"{f(b.get('false_alarms_per_hour'))}, after {f(a.get('false_alarms_per_hour'))}")
        lines.append(f"  model v{a.get('model_version')}: {'PROMOTED' if s.get('promoted') else 'not promoted'}"
                     f" -- {s.get('gate_reason')}; champion is v{a.get('champion_version')}")
    return "\n".join(lines)
