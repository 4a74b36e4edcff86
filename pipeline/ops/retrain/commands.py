"""The DVC and git commands a retrain runs: their output passed through and its tail kept, a
failure raised with the command's own words, ``dvc add`` that puts the git index back when it
fails."""

from __future__ import annotations

import os
import subprocess
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from pipeline.common.errors import HexfdiError
from pipeline.ops.retrain.files import write_atomic


class CommandFailed(HexfdiError):
    """A DVC or git command exited non-zero; the message carries the tail of its own output."""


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


def dvc_command(*args: str) -> list[str]:
    """``python -m dvc <args>`` with this interpreter (the dvc its venv installs)."""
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
        check_command(run, dvc_command("add", rel), repo)
    except CommandFailed:
        if saved is not None and index.read_bytes() != saved:
            write_atomic(index, saved)
        raise
