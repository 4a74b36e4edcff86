"""Planning an intake: which incoming flight files are added, quarantined (with their reason) or
skipped as duplicates, and where each one goes. Nothing moves here."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pipeline.ops.retrain.files import sha256_file, unique_name
from pipeline.ops.retrain.layout import FLIGHT_SUFFIXES, INCOMING_LABELS, LABEL_COLUMNS, LABELS, METADATA_FILES, Layout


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


def known_hashes(real_dir: Path) -> dict[str, Path]:
    """sha256 -> the first flight file of that content in the real-flight folder."""
    known = {}
    if real_dir.is_dir():
        for p in sorted(real_dir.rglob("*")):
            if p.is_file() and p.suffix.lower() in FLIGHT_SUFFIXES and p.name not in METADATA_FILES:
                known.setdefault(sha256_file(p), p)
    return known


def check_file(path: Path, label_rows: pd.DataFrame | None, params: dict) -> tuple[list[str], str]:
    """Ingest one file and run the validation suite, as ``hexfdi ingest`` does
    (:func:`pipeline.prep.ingest.ingest_checked`): (valid flight ids, reason when there are none).
    The reason names the file, and each failing flight with the suite's reason."""
    from pipeline.prep.ingest import ingest_checked

    res = ingest_checked([path], params.get("ingest"), label_rows, validate=params.get("validate"))
    if len(res.meta):
        return sorted(res.meta["flight_id"].astype(str)), ""
    failed = [q for q in res.quarantine if q.get("stage") == "validate"]
    if failed:
        return [], f"validation of {path.name}: " + " | ".join(f"flight {q['flight_id']}: {q['reason']}"
                                                             for q in failed)
    return [], f"ingest of {path.name}: " + ("; ".join(q["reason"] for q in res.quarantine)
                                             or "no flight could be read")


def read_incoming_labels(labels_path: Path | None) -> tuple[pd.DataFrame | None, str]:
    """The incoming labels.csv's rows (None: no file, or one that cannot be used) and, for one
    that cannot be used, the problem (naming the file)."""
    from pipeline.sources.csv_flights import read_labels

    if labels_path is None:
        return None, ""
    try:
        return read_labels(labels_path), ""
    except ValueError as exc:
        return None, str(exc)


def plan(incoming: Path, layout: Layout, params: dict, run_id: str) -> tuple[list[Item], list[str]]:
    """What to do with every incoming file (nothing moves yet). Returns (items, notes).

    A labels.csv that cannot be used is quarantined itself (its reason names the file and the
    problem); the flights are then checked without labels, and a note says so."""
    files, labels_path, other = incoming_files(incoming)
    notes = [f"{p}: not a flight log (.ulg / .csv), left in place" for p in other]
    labels, labels_problem = read_incoming_labels(labels_path)
    rows = {} if labels is None else {Path(str(r["file"])).name: r for r in labels.to_dict("records")}
    known = known_hashes(layout.real_dir)
    taken = {p.name for p in layout.real_dir.glob("*")} if layout.real_dir.is_dir() else set()
    qdir = layout.quarantine_root / run_id
    # names in the run's quarantine folder: what is there already, and the incoming labels' copy
    q_taken = {INCOMING_LABELS} | ({p.name for p in qdir.iterdir()} if qdir.is_dir() else set())
    items: list[Item] = []
    if labels_problem:
        digest = sha256_file(labels_path)
        items.append(Item(str(labels_path), str(qdir / unique_name(labels_path.name, q_taken, digest)), digest,
                          "quarantine", f"labels: {labels_problem}"))
        if files:
            notes.append(f"{labels_path}: not used ({labels_problem}); the flight files are checked and added "
                         f"without label rows")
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
