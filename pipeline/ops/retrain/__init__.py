"""``hexfdi retrain``: take new flight logs in, retrain with ``dvc repro``, let the gate decide
(:mod:`pipeline.ops.retrain.run` says how, step by step).

One job a module: :mod:`~pipeline.ops.retrain.layout` (where a retrain reads and writes),
:mod:`~pipeline.ops.retrain.files` (durable moves and writes), :mod:`~pipeline.ops.retrain.intake`
(which flights are added, quarantined or skipped), :mod:`~pipeline.ops.retrain.journal` (the
run's record and its moves), :mod:`~pipeline.ops.retrain.locks` (the retrain's lock and DVC's),
:mod:`~pipeline.ops.retrain.commands` (DVC and git), :mod:`~pipeline.ops.retrain.summary` (what a
run reports) and :mod:`~pipeline.ops.retrain.run` (the order of it all). The names callers use
are here.
"""

from pipeline.common.errors import HexfdiError
from pipeline.ops.retrain.commands import CommandFailed, CommandResult, Runner, check_command, dvc_add, run_command
from pipeline.ops.retrain.files import move_file, sha256_file, unique_name, write_atomic
from pipeline.ops.retrain.intake import Item, check_file, incoming_files, plan
from pipeline.ops.retrain.journal import apply_moves, merge_labels, save_journal
from pipeline.ops.retrain.layout import Layout
from pipeline.ops.retrain.locks import DvcBusy, Lock, RetrainLocked, clear_stale_dvc_locks
from pipeline.ops.retrain.run import (
    EXIT_DVC_BUSY,
    EXIT_FAILED,
    EXIT_LOCKED,
    EXIT_NOT_PROMOTED,
    EXIT_NOTHING_NEW,
    EXIT_PROMOTED,
    EXIT_USAGE,
    retrain,
)
from pipeline.ops.retrain.summary import format_summary

__all__ = [
    "EXIT_DVC_BUSY", "EXIT_FAILED", "EXIT_LOCKED", "EXIT_NOT_PROMOTED", "EXIT_NOTHING_NEW", "EXIT_PROMOTED",
    "EXIT_USAGE", "CommandFailed", "CommandResult", "DvcBusy", "HexfdiError", "Item", "Layout", "Lock",
    "RetrainLocked", "Runner", "apply_moves", "check_command", "check_file", "clear_stale_dvc_locks", "dvc_add",
    "format_summary", "incoming_files", "merge_labels", "move_file", "plan", "retrain", "run_command",
    "save_journal", "sha256_file", "unique_name", "write_atomic",
]
