"""Locks: the retrain's own (one retrain at a time) and DVC's, whose stale files a killed DVC
leaves behind are moved aside before each DVC command while a live DVC process is respected."""

from __future__ import annotations

import fcntl
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pipeline.common.errors import HexfdiError
from pipeline.ops.retrain.files import move_file, sha256_file, unique_name


class RetrainLocked(HexfdiError):
    """Another retrain holds the lock."""


class DvcBusy(HexfdiError):
    """A live DVC process (not this retrain's) holds one of the repository's DVC locks."""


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
