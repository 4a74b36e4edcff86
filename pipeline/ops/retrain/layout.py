"""Where a retrain reads and writes (repository-relative folders from params.yaml) and the names
of the files it knows."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

FLIGHT_SUFFIXES = (".ulg", ".csv")
LABELS = "labels.csv"
METADATA_FILES = {"labels.csv", "manifest.csv"}   # the simulator's metadata, not flights
LABEL_COLUMNS = ["file", "fault_motor", "fault_onset_s", "fault_severity"]
INCOMING_LABELS = "incoming-labels.csv"          # the incoming labels.csv, kept in the run's quarantine folder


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
