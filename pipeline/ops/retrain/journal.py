"""A retrain's journal (``data/retrain/journal.json``, written before anything moves) and
carrying out its moves, reason files and label merge, so that a run a crash interrupted is
finished by the next one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.ops.retrain.files import move_file, read_json_or_none, write_atomic
from pipeline.ops.retrain.layout import LABEL_COLUMNS, LABELS, Layout


def load_journal(layout: Layout) -> dict[str, Any] | None:
    """The journal of an unfinished run; None when there is none."""
    return read_json_or_none(layout.journal)


def save_journal(layout: Layout, journal: dict) -> None:
    write_atomic(layout.journal, json.dumps(journal, indent=2, default=str) + "\n")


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
