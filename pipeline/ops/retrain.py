"""``hexfdi retrain``: take new flight logs in, retrain with ``dvc repro``, let the gate decide.

One run, in order (each step is recorded in a journal so that a crash or kill is finished by the
next run instead of leaving files half-moved):

1. **Lock** ``data/retrain/retrain.lock`` (``flock``; the kernel releases it when the process dies).
   A second run while one holds it says so and exits with :data:`EXIT_LOCKED`. So while a retrain
   holds it, no other retrain's DVC process can be running: before each DVC command, DVC's own lock
   files left behind by a killed DVC (an empty or corrupt ``.dvc/tmp/rwlock``, one whose entries
   name processes that no longer run, a ``.dvc/tmp/lock`` nobody holds) are moved aside into
   ``data/retrain/stale-locks/<run id>/`` (:func:`clear_stale_dvc_locks`) and named in the summary.
   A DVC process that is alive (someone else's ``dvc`` in this repository) is respected: the
   retrain stops with :data:`EXIT_DVC_BUSY`.
2. **Recover** an unfinished run from ``data/retrain/journal.json``: complete its moves, then go on
   from the step it reached (``dvc add``, ``dvc repro``, summary). Then the ``--incoming`` folder of
   this call is taken in as a run of its own; if the interrupted run cannot be finished, the folder
   is left untouched and the summary says so.
3. **Plan**: every ``.ulg`` / ``.csv`` under the incoming folder (``labels.csv`` rows there give the
   labels) is hashed (sha256) and checked: a file whose content is already in the real-flight folder
   (or earlier in this batch) is a *duplicate*; the others are ingested and run through the
   pipeline's Great Expectations suite (:func:`pipeline.prep.validation.validate_flights`) -- a file with
   at least one valid flight is *added*, the rest are *quarantined* with their reasons.
4. **Move** (journal written first): added files into ``data/raw/real/`` (a name already taken
   there gets the content hash appended), their label rows merged into its ``labels.csv``;
   quarantined files and duplicates into ``data/quarantine/<run id>/`` each with a
   ``<name>.reason.json`` (which records the file's incoming path). A name already taken in the
   destination gets the content hash appended (and a counter if need be): a move never overwrites
   (:func:`move_file` refuses to). Files are moved (hard link + unlink, or copy + fsync + link +
   unlink across file systems), never deleted; the incoming labels.csv is kept in the quarantine
   folder of the run.
5. ``dvc add`` the real-flight folder (and the quarantine), then ``dvc repro``: the pipeline
   retrains and its track stage applies the champion gate (:func:`pipeline.ops.tracking.champion_gate`).
   A DVC or git command that fails ends the run with that command's own output in the message; a
   failed ``dvc add`` puts the git index back as it was before.
6. **Summary** (printed, ``data/retrain/last.json`` and ``data/retrain/history/<run id>.json``):
   flights added, quarantined, duplicates, metrics before and after, promoted or not and why.

Exit codes: :data:`EXIT_PROMOTED` 0, :data:`EXIT_FAILED` 1, :data:`EXIT_USAGE` 2,
:data:`EXIT_NOTHING_NEW` 3, :data:`EXIT_NOT_PROMOTED` 4, :data:`EXIT_LOCKED` 5,
:data:`EXIT_DVC_BUSY` 6.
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
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import pandas as pd

from pipeline.common.errors import HexfdiError

EXIT_PROMOTED, EXIT_FAILED, EXIT_USAGE, EXIT_NOTHING_NEW, EXIT_NOT_PROMOTED, EXIT_LOCKED = 0, 1, 2, 3, 4, 5
EXIT_DVC_BUSY = 6
FLIGHT_SUFFIXES = (".ulg", ".csv")
LABELS = "labels.csv"
METADATA_FILES = {"labels.csv", "manifest.csv"}   # the simulator's metadata, not flights
LABEL_COLUMNS = ["file", "fault_motor", "fault_onset_s", "fault_severity"]
INCOMING_LABELS = "incoming-labels.csv"          # the incoming labels.csv, kept in the run's quarantine folder


class RetrainLocked(HexfdiError):
    """Another retrain holds the lock."""


class DvcBusy(HexfdiError):
    """A live DVC process (not this retrain's) holds one of the repository's DVC locks."""


class CommandFailed(HexfdiError):
    """A DVC or git command exited non-zero; the message carries the tail of its own output."""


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


def write_atomic(path: Path, text: str | bytes) -> None:
    """Write a file so that a reader (or a crash) sees the old or the new content, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb" if isinstance(text, bytes) else "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _link_new(src: Path, dst: Path) -> None:
    """Give ``src``'s content the name ``dst`` too; refuses (FileExistsError) when ``dst`` exists,
    unlike ``os.rename``, which would overwrite it."""
    os.link(src, dst)


def move_file(src: Path, dst: Path, sha256: str) -> None:
    """Move ``src`` to ``dst`` without a moment where the content exists in neither place, and
    without ever overwriting: on one file system a hard link then an unlink of the source; across
    file systems a copy to a temporary name, fsync, link, then unlink. A ``dst`` that holds other
    content is an error (the caller picks unique names, :func:`unique_name`). Idempotent: a move
    that a crash interrupted is completed by calling it again."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not src.exists():
        if dst.exists() and sha256_file(dst) == sha256:
            return  # done before the crash
        raise HexfdiError(f"{src}: vanished before it reached {dst} (content {sha256[:12]})")
    if dst.exists():
        if sha256_file(dst) == sha256:
            os.unlink(src)  # the link or copy completed; only the source's unlink was left
            _fsync_dir(src.parent)
            return
        raise HexfdiError(f"{src}: not moved, {dst} exists with other content (it is never overwritten)")
    try:
        _link_new(src, dst)
    except FileExistsError:
        raise HexfdiError(f"{src}: not moved, {dst} appeared meanwhile (it is never overwritten)") from None
    except OSError as exc:
        if exc.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP):
            raise
        tmp = dst.with_name(f".{dst.name}.partial")
        shutil.copy2(src, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        if sha256_file(tmp) != sha256:
            raise HexfdiError(f"{src}: copy to {dst} does not match its hash")
        try:
            _link_new(tmp, dst)
        except FileExistsError:
            raise HexfdiError(f"{src}: not moved, {dst} appeared meanwhile (it is never overwritten)") from None
        finally:
            os.unlink(tmp)
    _fsync_dir(dst.parent)
    os.unlink(src)
    _fsync_dir(src.parent)


def unique_name(name: str, taken: set[str], sha256: str) -> str:
    """``name``, or when a file of that name is already in ``taken`` (the destination folder's
    names, and those given out so far), ``<stem>-<first 8 hex of the hash><suffix>``, then with
    ``-2``, ``-3``... The name returned is added to ``taken``."""
    p = Path(name)
    out, i = name, 1
    while out in taken:
        out = f"{p.stem}-{sha256[:8]}{p.suffix}" if i == 1 else f"{p.stem}-{sha256[:8]}-{i}{p.suffix}"
        i += 1
    taken.add(out)
    return out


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
    """Ingest one file and run the validation suite, as ``hexfdi ingest`` does
    (:func:`pipeline.prep.ingest.ingest_checked`): (valid flight ids, reason when there are none)."""
    from pipeline.prep.ingest import ingest_checked

    res = ingest_checked([path], params.get("ingest"), label_rows, validate=params.get("validate"))
    if len(res.meta):
        return sorted(res.meta["flight_id"].astype(str)), ""
    failed = [q for q in res.quarantine if q.get("stage") == "validate"]
    if failed:
        return [], "validation: " + " | ".join(f"{q['flight_id']}: {q['reason']}" for q in failed)
    return [], "ingest: " + ("; ".join(q["reason"] for q in res.quarantine) or "no flight could be read")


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
    # names in the run's quarantine folder: what is there already, and the incoming labels' copy
    q_taken = {INCOMING_LABELS} | ({p.name for p in qdir.iterdir()} if qdir.is_dir() else set())
    items: list[Item] = []
    # of two files with the same content, the one with a label row is the one added
    for p in sorted(files, key=lambda f: (f.name not in rows, str(f))):
        digest = sha256_file(p)
        row = rows.get(p.name)
        label = None if row is None else {k: row.get(k) for k in LABEL_COLUMNS if k in row}
        if digest in known:
            items.append(Item(str(p), str(qdir / unique_name(p.name, q_taken, digest)), digest, "duplicate",
                              f"duplicate of {known[digest].relative_to(layout.repo)} (sha256 {digest[:12]})",
                              label=label))
            continue
        one = None if labels is None else labels[labels["file"].map(lambda f: Path(str(f)).name) == p.name]
        valid, reason = check_file(p, one, params)
        if not valid:
            items.append(Item(str(p), str(qdir / unique_name(p.name, q_taken, digest)), digest, "quarantine",
                              reason, label=label))
            continue
        name = unique_name(p.name, taken, digest)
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
@dataclass
class CommandResult:
    """What a command did: its exit status and the tail of what it printed (stdout and stderr)."""

    code: int
    output: str = ""


Runner = Callable[[list[str], Path], CommandResult]
TAIL_LINES = 40   # lines of a failed command's own output quoted in the retrain's message


def run_command(cmd: list[str], cwd: Path) -> CommandResult:
    """Run a command, its output passed through to stderr as it comes; its exit status and the
    last :data:`TAIL_LINES` lines it printed."""
    print("+ " + _shown(cmd), file=sys.stderr, flush=True)
    env = dict(os.environ)
    # the stages' `python` must be this interpreter (cron and systemd start with a bare PATH)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    tail: deque[str] = deque(maxlen=TAIL_LINES)
    with subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          errors="replace") as proc:
        for line in proc.stdout:
            sys.stderr.write(line)
            tail.append(line)
        code = proc.wait()
    sys.stderr.flush()
    return CommandResult(code, "".join(tail))


def _dvc(*args: str) -> list[str]:
    return [sys.executable, "-m", "dvc", *args]


def _shown(cmd: list[str]) -> str:
    """The command as a person would type it (``dvc add x``, not ``/venv/bin/python -m dvc add x``)."""
    if cmd[:3] == [sys.executable, "-m", "dvc"]:
        cmd = ["dvc", *cmd[3:]]
    return " ".join(cmd)


def check_command(run: Runner, cmd: list[str], cwd: Path) -> CommandResult:
    """Run ``cmd``; a non-zero exit raises :class:`CommandFailed` quoting the command's own output."""
    res = run(cmd, cwd)
    if res.code != 0:
        said = "\n".join("    " + line for line in res.output.rstrip().splitlines()) or "    (it printed nothing)"
        raise CommandFailed(f"{_shown(cmd)} failed (exit {res.code}); it said:\n{said}")
    return res


def git_tracked(repo: Path, path: Path) -> bool:
    r = subprocess.run(["git", "ls-files", "--error-unmatch", str(path.relative_to(repo))], cwd=repo,
                       capture_output=True)
    return r.returncode == 0


def _git_index(repo: Path) -> Path | None:
    """The git index file of ``repo`` (None outside git)."""
    r = subprocess.run(["git", "rev-parse", "--git-path", "index"], cwd=repo, capture_output=True, text=True)
    return (repo / r.stdout.strip()) if r.returncode == 0 and r.stdout.strip() else None


def dvc_add(repo: Path, path: Path, run: Runner) -> None:
    """``dvc add`` a folder; a folder git tracks so far is handed over to DVC first (``git rm
    --cached``). When a command fails, the git index is put back as it was before and the failure
    (:class:`CommandFailed`, with the command's own output) is raised."""
    if not path.exists():
        return
    rel = str(path.relative_to(repo))
    index = _git_index(repo) if (repo / ".git").exists() else None
    saved = index.read_bytes() if index is not None and index.exists() else None
    try:
        if index is not None and git_tracked(repo, path):
            check_command(run, ["git", "rm", "-r", "--cached", "-q", rel], repo)
        check_command(run, _dvc("add", rel), repo)
    except CommandFailed:
        if saved is not None and index.read_bytes() != saved:
            write_atomic(index, saved)
        raise


# ------------------------------------------------------------------------- DVC's own locks
def _flock_free(path: Path) -> bool:
    """True when no process holds an ``flock`` on ``path`` (DVC's ``zc.lockfile`` locks are flocks,
    released by the kernel when their process dies)."""
    with _holding(path) as free:
        return free


@contextmanager
def _holding(path: Path):
    """Hold an ``flock`` on ``path`` (created if need be) while the block runs, as DVC does on
    ``.dvc/tmp/rwlock.lock`` while it edits the rwlock; yields False, holding nothing, when a
    process holds it already."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _dvc_alive(pid: int) -> bool:
    """Whether ``pid`` is a running DVC process. A pid that runs something without ``dvc`` in its
    command line was reused by the system after the DVC process ended; a zombie has ended."""
    import psutil

    try:
        proc = psutil.Process(pid)
        if proc.status() == psutil.STATUS_ZOMBIE:
            return False
        return any("dvc" in part for part in proc.cmdline())
    except psutil.NoSuchProcess:
        return False
    except psutil.AccessDenied:
        return True   # cannot tell: respect it


def _rwlock_entries(data: Any) -> list[dict]:
    """The ``{"pid", "cmd", "path"}`` entries of a parsed ``.dvc/tmp/rwlock`` (DVC's schema: ``{"write":
    {path: info}, "read": {path: [info]}}``); ValueError when it does not follow the schema."""
    if not isinstance(data, dict) or set(data) - {"read", "write"}:
        raise ValueError("not DVC's {read, write} structure")
    out = []
    for mode in ("write", "read"):
        table = data.get(mode, {})
        if not isinstance(table, dict):
            raise ValueError(f"'{mode}' is not a mapping")
        for path, infos in table.items():
            for info in infos if isinstance(infos, list) else [infos]:
                if not isinstance(info, dict) or not isinstance(info.get("pid"), int):
                    raise ValueError(f"an entry of '{mode}' for {path!r} has no integer pid")
                out.append({"mode": mode, "path": path, "pid": info["pid"], "cmd": str(info.get("cmd", ""))})
    return out


def _move_aside(src: Path, aside_dir: Path, reason: str, repo: Path) -> dict:
    aside_dir.mkdir(parents=True, exist_ok=True)
    digest = sha256_file(src)
    dst = aside_dir / unique_name(src.name, {p.name for p in aside_dir.iterdir()}, digest)
    move_file(src, dst, digest)
    print(f"retrain: moved DVC's stale {src.relative_to(repo)} aside to {dst.relative_to(repo)} ({reason})",
          file=sys.stderr)
    return {"file": str(src.relative_to(repo)), "moved_to": str(dst.relative_to(repo)), "reason": reason}


def clear_stale_dvc_locks(repo: Path, aside_dir: Path) -> list[dict]:
    """Make DVC's lock files safe to run DVC on, called before each DVC command of a retrain (whose
    own lock means no other retrain's DVC can be running):

    - ``.dvc/tmp/rwlock`` that is empty, not JSON or not DVC's schema (a DVC killed while writing
      it), or whose every entry names a process that no longer runs (a DVC killed while a stage
      ran), is moved into ``aside_dir`` (never deleted);
    - an entry naming a live DVC process, or ``.dvc/tmp/lock`` / ``rwlock.lock`` held by one, is
      someone else's DVC at work: :class:`DvcBusy`.

    A ``.dvc/tmp/lock`` nobody holds is DVC's idle state (DVC leaves the file after every command
    and only a held ``flock`` blocks), so it stays. Returns what was moved: ``[{file, moved_to,
    reason}]``."""
    tmp = repo / ".dvc" / "tmp"

    def busy(lock: Path) -> DvcBusy:
        owner = lock.read_text(errors="replace").strip() or "unknown"
        return DvcBusy(f"{lock.relative_to(repo)} is held by a running DVC process (pid {owner}); the retrain "
                       f"did not run DVC. Run it again when that process has ended.")

    lock = tmp / "lock"
    if lock.exists() and not _flock_free(lock):
        raise busy(lock)
    rw = tmp / "rwlock"
    if not rw.exists():
        return []
    with _holding(tmp / "rwlock.lock") as held:   # no DVC edits the rwlock while it is read and moved
        if not held:
            raise busy(tmp / "rwlock.lock")
        return _clear_rwlock(rw, aside_dir, repo)


def _clear_rwlock(rw: Path, aside_dir: Path, repo: Path) -> list[dict]:
    text = rw.read_text(errors="replace")
    try:
        entries = _rwlock_entries(json.loads(text))
    except ValueError as exc:   # json.JSONDecodeError is a ValueError
        what = "empty" if not text.strip() else f"corrupt ({exc})"
        return [_move_aside(rw, aside_dir, f"{what}: DVC refuses to run with it", repo)]
    live = [e for e in entries if _dvc_alive(e["pid"])]
    if live:
        who = "; ".join(f"pid {e['pid']} ({e['cmd']}) {e['mode']}s {e['path']}" for e in live)
        raise DvcBusy(f"{rw.relative_to(repo)}: a DVC process is running in this repository: {who}. The retrain did "
                      f"not run DVC; run it again when that process has ended.")
    if not entries:
        return []
    dead = ", ".join(sorted({f"pid {e['pid']} ({e['cmd']})" for e in entries}))
    return [_move_aside(rw, aside_dir, f"its entries name processes that no longer run: {dead}", repo)]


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
    """The whole retrain (see the module docstring). Returns (exit code, summary); when an
    interrupted run was finished first, its summary is the returned one's ``recovered_run``."""
    from pipeline.common.params import load_params, repo_root

    repo = Path(repo).resolve() if repo else repo_root()
    params = load_params(repo / "params.yaml")
    layout = Layout.of(repo, params)
    incoming = Path(incoming).resolve()
    if not incoming.is_dir():
        raise HexfdiError(f"--incoming {incoming}: no such folder")
    clock = now or (lambda: datetime.now(timezone.utc))
    with Lock(layout.lock):
        first = None
        journal = _read(layout.journal)
        if journal is not None:
            if dry_run:
                return EXIT_FAILED, {"error": f"an unfinished retrain ({journal['run_id']}) is recorded in "
                                              f"{layout.journal}; run without --dry-run to finish it"}
            print(f"retrain: finishing the interrupted run {journal['run_id']} (phase {journal['phase']}), "
                  f"then {incoming}", file=sys.stderr)
            journal["recovered"] = True
            code, first = _carry_out(repo, layout, journal, run)
            if code in (EXIT_FAILED, EXIT_DVC_BUSY):
                first["incoming_not_taken"] = str(incoming)
                first["message"] += (f"; {incoming} was not taken in (nothing of it moved): the interrupted "
                                     f"run comes first")
                _write_summary(layout, first)
                return code, first
        stamp = clock().strftime("%Y%m%dT%H%M%S%fZ")
        if first is not None and stamp <= first["run_id"]:
            stamp = first["run_id"] + "-next"
        items, notes = plan(incoming, layout, params, stamp)
        journal = {"run_id": stamp, "incoming": str(incoming), "phase": "planned",
                   "items": [it.to_dict() for it in items], "notes": notes, "before": _snapshot(repo),
                   "started": time.time(), "recovered": False}
        _, labels_path, _ = incoming_files(incoming)
        if labels_path is not None and items:
            journal["incoming_labels"] = {"src": str(labels_path), "sha256": sha256_file(labels_path),
                                          "dst": str(layout.quarantine_root / stamp / INCOMING_LABELS)}
        if dry_run:
            return _finish(layout, journal, "dry run: nothing moved", dry_run=True)
        if not items:
            if first is not None:
                first["message"] = "; ".join(m for m in (first["message"], f"nothing new in {incoming}") if m)
                _write_summary(layout, first)
                return first["exit_code"], first
            return _finish(layout, journal, f"nothing new in {incoming}", keep_history=False)
        save_journal(layout, journal)
        code, summary = _carry_out(repo, layout, journal, run)
        if first is not None:
            summary["recovered_run"] = first
            _write_summary(layout, summary)
        return code, summary


def _carry_out(repo: Path, layout: Layout, journal: dict, run: Runner) -> tuple[int, dict]:
    """Take a journaled run from the phase it reached to the end: moves, ``dvc add``, ``dvc
    repro``, summary. A failed DVC or git command, or a live DVC process in the way, ends it with
    the journal kept (the next retrain repeats the step) and the reason in the summary."""
    aside = layout.state_dir / "stale-locks" / journal["run_id"]

    def dvc_ready() -> None:
        moved = clear_stale_dvc_locks(repo, aside)
        if moved:
            journal.setdefault("stale_locks", []).extend(moved)
            save_journal(layout, journal)

    try:
        if journal["phase"] == "planned":
            apply_moves(journal, layout)
            journal["phase"] = "moved"
            save_journal(layout, journal)
        added = [it for it in journal["items"] if it["kind"] == "add"]
        if not added:
            dvc_ready()
            dvc_add(repo, layout.quarantine_root, run)
            journal["phase"] = "done"
            return _finish(layout, journal, "no new valid flight: nothing to retrain on")
        if journal["phase"] == "moved":
            dvc_ready()
            dvc_add(repo, layout.real_dir, run)
            dvc_ready()
            dvc_add(repo, layout.quarantine_root, run)
            journal["phase"] = "added"
            save_journal(layout, journal)
        if journal["phase"] in ("added", "reproducing"):
            dvc_ready()
            journal["phase"] = "reproducing"
            save_journal(layout, journal)
            res = run(_dvc("repro"), repo)
            if res.code != 0:
                journal["phase"] = "added"  # the next run repeats dvc repro
                save_journal(layout, journal)
                return _failed(layout, journal, EXIT_FAILED,
                               f"dvc repro failed (exit {res.code}); the flights are added, the next retrain "
                               f"runs dvc repro again. Its last lines:\n{res.output.rstrip()}")
            journal["phase"] = "reproduced"
            save_journal(layout, journal)
    except DvcBusy as exc:
        return _failed(layout, journal, EXIT_DVC_BUSY, str(exc))
    except CommandFailed as exc:
        return _failed(layout, journal, EXIT_FAILED, f"{exc}\nThe next retrain repeats this step.")
    journal["phase"] = "done"
    return _finish(layout, journal, "")


def _failed(layout: Layout, journal: dict, code: int, message: str) -> tuple[int, dict]:
    """A run that stopped before its end: the summary says why; the journal stays for the next run."""
    summary = _summary(layout, journal, message)
    summary["exit_code"] = code
    _write_summary(layout, summary)
    return code, summary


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
            "stale_locks": list(journal.get("stale_locks", [])),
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
    """The summary as a few lines for people (an interrupted run finished first comes first)."""
    if "error" in s:
        return f"retrain: {s['error']}"
    lines = [format_summary(s["recovered_run"])] if s.get("recovered_run") else []
    lines += [f"retrain {s['run_id']}{' (dry run)' if s.get('dry_run') else ''}"
              f"{' (recovered an interrupted run)' if s.get('recovered') else ''}: {len(s['added'])} added, "
              f"{len(s['quarantined'])} quarantined, {len(s['duplicates'])} duplicates"]
    for key, verb in (("added", "add"), ("quarantined", "quarantine"), ("duplicates", "duplicate")):
        for it in s[key]:
            extra = f" ({len(it['flights'])} flights)" if key == "added" else f": {it['reason']}"
            lines.append(f"  {verb:10s} {it['from']} -> {it['file']}{extra}")
    for it in s.get("stale_locks", []):
        lines.append(f"  stale lock {it['file']} -> {it['moved_to']}: {it['reason']}")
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
