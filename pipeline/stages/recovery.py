"""DVC stage ``recovery``: the closed loop -- detection, reallocation, landing -- and how many
vehicles it saves (:mod:`pipeline.closedloop.study`, params ``recovery``).

The same faulty flights fly once per policy (none, hexfdi with the exported runtime in the loop,
the oracle at each delay); healthy flights (a soak sample) fly with hexfdi in the loop. Writes
reports/recovery.json, reports/recovery.md, reports/recovery.png (survival and altitude loss
against the detection delay) and reports/recovery_flights.png (one flight per policy).

``python -m pipeline.stages.recovery --full`` runs the full study (``recovery.full`` taken as true)
and writes the same files as ``reports/recovery_full.*`` instead (not DVC outputs: a report
committed beside the default one, with the command that made it)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from pipeline.closedloop.report import build_report, report_md
from pipeline.closedloop.study import run_study
from pipeline.common.errors import ParamError
from pipeline.common.io import run_stage, stage_timer, write_json
from pipeline.common.parallel import ParallelConfig
from pipeline.common.params import block, load_params, require
from pipeline.reports.figures import recovery_figure, recovery_flights_figure

DETECTOR = "models/detector.npz"
OUTS = ("reports/recovery.json", "reports/recovery.md", "reports/recovery.png", "reports/recovery_flights.png")
# --full (not a DVC run): reports/recovery_full.json, .md, .png, _flights.png, committed beside the stage's outputs
FULL_OUTS = tuple(p.replace("recovery", "recovery_full", 1) for p in OUTS)


def main(argv: list[str] | None = None) -> int:
    full = "--full" in (sys.argv[1:] if argv is None else argv)
    params = load_params()
    r = block(params, "recovery")
    if full:
        r["full"] = True
    report_path, table, figure, flights = FULL_OUTS if full else OUTS
    seed = int(require(r, "seed", "recovery"))
    for other in ("simulate", "generalize", "soak"):
        if seed == int(require(block(params, other), "seed", other)) or seed + 1 == int(block(params, other)["seed"]):
            raise ParamError("recovery.seed", f"its flights (seeds {seed}, {seed + 1}) must be new: {other}.seed is taken")
    with stage_timer("recovery"):
        t0 = time.perf_counter()
        study = run_study(r, block(params, "simulate"), block(params, "airframes"), block(params, "soak"), DETECTOR,
                          parallel=ParallelConfig.from_params(block(params, "parallel")))
        command = ("python -m pipeline.stages.recovery --full" if full else
                   "dvc repro recovery" + (" (recovery.full: true)" if study["full"] else ""))
        report = build_report(study, r, command, time.perf_counter() - t0)
        write_json(report_path, report)
        Path(table).write_text(report_md(report, Path(figure).name, Path(flights).name))
        recovery_figure(report, figure)
        recovery_flights_figure(study["examples"], flights)
        g, h = report["goal"], report["healthy"]
        print(f"recovery: {report['faulty_flights']} faulty flights x {len(report['policies'])} policies, "
              f"{h['flights']} healthy; hexa stops survival hexfdi {g['hexfdi']}, oracle_0 {g['oracle_0']}, none "
              f"{g['none']}; healthy reallocated {h['reallocated']}; {report['seconds']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
