"""Durable file operations of a retrain: content hashes, atomic writes, moves that never lose or
overwrite a file, collision-free names."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

from pipeline.common.errors import HexfdiError


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def fsync_dir(path: Path) -> None:
    """Flush a folder's entries (a new, renamed or removed name) to disk."""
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
    fsync_dir(path.parent)


def read_json_or_none(path: Path) -> Any:
    """The parsed JSON of ``path``; None when it is missing or not JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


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
            fsync_dir(src.parent)
            return
        raise HexfdiError(f"{src}: not moved, {dst} exists with other content (it is never overwritten)")
    try:
        _link_new(src, dst)
    except FileExistsError:
        raise HexfdiError(f"{src}: not moved, {dst} appeared meanwhile (it is never overwritten)") from None
    except OSError as exc:
        if exc.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP):
            raise
        _copy_new(src, dst, sha256)
    fsync_dir(dst.parent)
    os.unlink(src)
    fsync_dir(src.parent)


def _copy_new(src: Path, dst: Path, sha256: str) -> None:
    """Give ``src``'s content the name ``dst`` on another file system: a copy to a temporary name,
    fsync, a check of its hash, then a link that refuses an existing ``dst``."""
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
