"""``hexfdi retrain``: take new flight logs in, retrain with ``dvc repro``, let the gate decide.

One run, in order (each step is recorded in a journal so that a crash or kill is finished by the
next run instead of leaving files half-moved):

1. **Lock** ``data/retrain/retrain.lock`` (``flock``; the kernel releases it when the process dies).
   A second run while one holds it says so and exits with :data:`EXIT_LOCKED`. So while a retrain
   holds it, no other retrain's DVC process can be running: before each DVC command, DVC's own lock
   files left behind by a killed DVC (an empty or corrupt ``.dvc/tmp/rwlock``, one whose entries
   name processes that no longer run, a ``.dvc/tmp/lock`` nobody holds) are moved aside into
   ``data/retrain/stale-locks/<run id>/``
   (:func:`pipeline.ops.retrain.locks.clear_stale_dvc_locks`) and named in the summary.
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
   (:func:`pipeline.ops.retrain.files.move_file` refuses to). Files are moved (hard link +
   unlink, or copy + fsync + link + unlink across file systems), never deleted; the incoming
   labels.csv is kept in the quarantine folder of the run.
5. ``dvc add`` the real-flight folder (and the quarantine), then ``dvc repro``: the pipeline
   retrains and its track stage applies the champion gate (:func:`pipeline.ops.gate.champion_gate`).
   A DVC or git command that fails ends the run with that command's own output in the message; a
   failed ``dvc add`` puts the git index back as it was before.
6. **Summary** (printed, ``data/retrain/last.json`` and ``data/retrain/history/<run id>.json``):
   flights added, quarantined, duplicates, metrics before and after, promoted or not and why.

Exit codes: :data:`EXIT_PROMOTED` 0, :data:`EXIT_FAILED` 1, :data:`EXIT_USAGE` 2,
:data:`EXIT_NOTHING_NEW` 3, :data:`EXIT_NOT_PROMOTED` 4, :data:`EXIT_LOCKED` 5,
:data:`EXIT_DVC_BUSY` 6.
"""

from __future__ import annotations

import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from pipeline.common.errors import HexfdiError
from pipeline.ops.retrain.commands import CommandFailed, Runner, dvc_add, dvc_command, run_command
from pipeline.ops.retrain.files import sha256_file
from pipeline.ops.retrain.intake import incoming_files, plan
from pipeline.ops.retrain.journal import apply_moves, load_journal, save_journal
from pipeline.ops.retrain.layout import INCOMING_LABELS, Layout
from pipeline.ops.retrain.locks import DvcBusy, Lock, clear_stale_dvc_locks
from pipeline.ops.retrain.summary import build_summary, snapshot, write_summary

EXIT_PROMOTED, EXIT_FAILED, EXIT_USAGE, EXIT_NOTHING_NEW, EXIT_NOT_PROMOTED, EXIT_LOCKED = 0, 1, 2, 3, 4, 5
EXIT_DVC_BUSY = 6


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
        journal = load_journal(layout)
        if journal is not None:
            if dry_run:
                return EXIT_FAILED, {"error": f"an unfinished retrain ({journal['run_id']}) is recorded in "
                                              f"{layout.journal}; run without --dry-run to finish it"}
            code, first = _recover(repo, layout, journal, incoming, run)
            if code in (EXIT_FAILED, EXIT_DVC_BUSY):
                return code, first
        stamp = clock().strftime("%Y%m%dT%H%M%S%fZ")
        if first is not None and stamp <= first["run_id"]:
            stamp = first["run_id"] + "-next"
        journal = _new_journal(repo, layout, params, incoming, stamp)
        if dry_run:
            return _finish(layout, journal, "dry run: nothing moved", dry_run=True)
        if not journal["items"]:
            if first is not None:
                first["message"] = "; ".join(m for m in (first["message"], f"nothing new in {incoming}") if m)
                write_summary(layout, first)
                return first["exit_code"], first
            return _finish(layout, journal, f"nothing new in {incoming}", keep_history=False)
        save_journal(layout, journal)
        code, summary = _carry_out(repo, layout, journal, run)
        if first is not None:
            summary["recovered_run"] = first
            write_summary(layout, summary)
        return code, summary


def _recover(repo: Path, layout: Layout, journal: dict, incoming: Path, run: Runner) -> tuple[int, dict]:
    """Finish the interrupted run of ``journal``. When it cannot be finished, its summary says that
    ``incoming`` was not taken in (nothing of it moved)."""
    print(f"retrain: finishing the interrupted run {journal['run_id']} (phase {journal['phase']}), "
          f"then {incoming}", file=sys.stderr)
    journal["recovered"] = True
    code, first = _carry_out(repo, layout, journal, run)
    if code in (EXIT_FAILED, EXIT_DVC_BUSY):
        first["incoming_not_taken"] = str(incoming)
        first["message"] += (f"; {incoming} was not taken in (nothing of it moved): the interrupted "
                             f"run comes first")
        write_summary(layout, first)
    return code, first


def _new_journal(repo: Path, layout: Layout, params: dict, incoming: Path, run_id: str) -> dict:
    """The journal of a run that takes ``incoming`` in: its plan, the metrics before, and where the
    incoming labels.csv is kept (when anything is taken in; one that cannot be used is an item of
    the plan, quarantined with its reason)."""
    items, notes = plan(incoming, layout, params, run_id)
    journal = {"run_id": run_id, "incoming": str(incoming), "phase": "planned",
               "items": [it.to_dict() for it in items], "notes": notes, "before": snapshot(repo),
               "started": time.time(), "recovered": False}
    _, labels_path, _ = incoming_files(incoming)
    quarantined_itself = any(it.src == str(labels_path) for it in items)   # a labels.csv that cannot be used
    if labels_path is not None and items and not quarantined_itself:
        journal["incoming_labels"] = {"src": str(labels_path), "sha256": sha256_file(labels_path),
                                      "dst": str(layout.quarantine_root / run_id / INCOMING_LABELS)}
    return journal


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
            res = run(dvc_command("repro"), repo)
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
    summary = build_summary(layout, journal, message)
    summary["exit_code"] = code
    write_summary(layout, summary)
    return code, summary


def _finish(layout: Layout, journal: dict, message: str, dry_run: bool = False,
            keep_history: bool = True) -> tuple[int, dict]:
    summary = build_summary(layout, journal, message)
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
            write_summary(layout, summary)
        if layout.journal.exists():
            os.unlink(layout.journal)  # the run is complete; its record is the history file
    return code, summary
