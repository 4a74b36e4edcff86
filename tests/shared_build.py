"""Things the whole test run builds once and shares across pytest-xdist workers (the tiny pipeline
repo): each in its own folder of the run's shared folder, started early in the background by the
controlling process (:func:`start`) and waited for by the tests that need it (:func:`wait`); built
by the first test that needs it, under a file lock, when nothing started it.

A build folder holds ``.started`` (the background build's pid) while it runs, then ``.done`` or
``.failed`` (the error), and ``build.log`` (what the background build printed).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Callable

SHARED_ENV = "HEXFDI_TEST_SHARED"   # the run's shared folder, set by the controlling process
WAIT_S = 1800.0                     # the longest a test waits for a build (s): a bound, not a timing check


def shared_root() -> Path:
    """The run's shared folder (made by the controlling process; made here when run alone)."""
    if SHARED_ENV not in os.environ:
        os.environ[SHARED_ENV] = tempfile.mkdtemp(prefix="hexfdi-tests-")
    return Path(os.environ[SHARED_ENV])


def start(name: str, argv: list[str], env: dict | None = None) -> subprocess.Popen:
    """Start building ``name`` in the background: ``argv`` + [its folder], its output in build.log."""
    folder = shared_root() / name
    folder.mkdir(parents=True, exist_ok=True)
    log = open(folder / "build.log", "wb")
    proc = subprocess.Popen([*argv, str(folder)], stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)
    log.close()
    (folder / ".started").write_text(str(proc.pid))
    return proc


def run_build(folder: Path, build: Callable[[Path], None]) -> None:
    """``build(folder)`` then ``.done``; on any error ``.failed`` with its traceback (and re-raised)."""
    try:
        build(folder)
    except BaseException:
        (folder / ".failed").write_text(traceback.format_exc())
        raise
    (folder / ".done").write_text("")


def wait(name: str, build: Callable[[Path], None], timeout_s: float = WAIT_S) -> Path:
    """The folder of ``name`` once built: waits for the background build when one was started,
    else builds it here (one worker builds, the others wait on its lock). A failed build raises
    RuntimeError with its error and the end of its log."""
    from filelock import FileLock

    folder = shared_root() / name
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / ".started").exists():
        with FileLock(str(folder) + ".lock", timeout=timeout_s):
            if not (folder / ".done").exists() and not (folder / ".failed").exists():
                run_build(folder, build)
    deadline = time.monotonic() + timeout_s
    while not (folder / ".done").exists():
        if (folder / ".failed").exists():
            log = (folder / "build.log").read_text(errors="replace")[-6000:] if (folder / "build.log").exists() else ""
            raise RuntimeError(f"the shared build {name!r} failed:\n{(folder / '.failed').read_text()}\n{log}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"the shared build {name!r} did not finish within {timeout_s:.0f} s")
        time.sleep(0.2)
    return folder


def main_build(build: Callable[[Path], None]) -> int:
    """A background build's entry point: ``python tests/<module>.py FOLDER``."""
    if len(sys.argv) != 2:
        print(f"usage: {sys.argv[0]} FOLDER", file=sys.stderr)
        return 2
    try:
        run_build(Path(sys.argv[1]), build)
    except BaseException:
        traceback.print_exc()
        return 1
    return 0
