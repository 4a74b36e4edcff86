"""DVC stage ``report``: reports/tables.md from reports/metrics.json."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.io import run_stage, read_json, stage_timer
from pipeline.report_tables import build_tables

METRICS, OUT = "reports/metrics.json", "reports/tables.md"


def main() -> int:
    with stage_timer("report"):
        Path(OUT).write_text(build_tables(read_json(METRICS)))
    return 0


if __name__ == "__main__":
    run_stage(main)
