"""DVC stage ``report``: reports/tables.md from reports/metrics.json, and reports/headline.json
(DVC's one metrics file, :mod:`pipeline.reports.headline`) from metrics, generalization, latency, export,
soak and recovery."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.reports.headline import headline
from pipeline.reports.tables import build_tables

METRICS, OUT = "reports/metrics.json", "reports/tables.md"
GENERALIZATION, LATENCY, EXPORT = "reports/generalization.json", "reports/latency.json", "reports/export.json"
SOAK, RECOVERY = "reports/soak.json", "reports/recovery.json"
HEADLINE = "reports/headline.json"


def _read(path: str):
    return read_json(path) if Path(path).exists() else None


def main() -> int:
    with stage_timer("report"):
        metrics = read_json(METRICS)
        Path(OUT).write_text(build_tables(metrics))
        head = headline(metrics, _read(GENERALIZATION), _read(LATENCY), _read(EXPORT), soak=_read(SOAK), recovery=_read(RECOVERY))
        write_json(HEADLINE, head)
        print("report: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in head.items()),
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
