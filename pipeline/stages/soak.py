"""DVC stage ``soak``: the shipped detector and every baseline on hours of healthy flight.

Conditions (every alarm on them is false): ``simulated``, the soak's own long healthy flights
(stage simulate_soak, params ``soak``); each ood set's healthy flights (data/test_sets, when
``soak.ood_sets``); the real healthy logs of ``generalize.real_logs`` of the detector's motor
count (when ``soak.real_logs``). The detector is the exported runtime with its alarm rule as
shipped; the baselines' per-window verdicts go through the same rule (params ``alarm``).
Writes reports/soak.json, reports/soak.md and reports/soak_worst.png (:mod:`pipeline.soak.run`,
:mod:`pipeline.soak.scoring`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd

from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.evaluation.alarm import alarm_block
from pipeline.evaluation.generalization import GENERALIZE_KEYS, load_test_sets
from pipeline.models.baselines import load_saved
from pipeline.prep.windowing import Context, Normalizer
from pipeline.reports.figures import soak_figure
from pipeline.soak.flights import SOAK_KEYS
from pipeline.soak.run import MODEL, healthy_conditions, rule_variants, score_conditions, worst_case
from pipeline.soak.scoring import rule_tradeoff, table_md

DETECTOR, NORM, BASELINES = "models/detector.npz", "data/processed/norm.json", "models/baselines"
SOAK_FLIGHTS, TEST_SETS = "data/soak", "data/test_sets"
REPORT, TABLE, FIGURE = "reports/soak.json", "reports/soak.md", "reports/soak_worst.png"


def _log(msg: str) -> None:
    print(f"soak: {msg}", file=sys.stderr)


def main() -> int:
    params = load_params()
    s = check_keys(block(params, "soak"), SOAK_KEYS, "soak")
    g = check_keys(block(params, "generalize"), GENERALIZE_KEYS, "generalize")
    real_dir = require(g, "real_logs", "generalize")
    alarm, confidence = alarm_block(params), float(require(s, "confidence", "soak"))
    mission = require(block(params, "simulate"), "mission", "simulate")
    variants = rule_variants(require(s, "rule_variants", "soak"))
    workers = max(1, int(require(block(params, "parallel"), "n_jobs", "parallel")))
    with stage_timer("soak"):
        from hexfdi_runtime import Detector

        det = Detector.load(DETECTOR)
        norm_info = read_json(NORM)
        baselines = {p.stem: load_saved(p) for p in sorted(Path(BASELINES).glob("*.joblib"))}
        test_sets = load_test_sets(TEST_SETS)
        real = None
        if require(s, "real_logs", "soak") and real_dir:
            from pipeline.prep.ingest import ingest_paths

            res = ingest_paths([real_dir], block(params, "ingest"))
            real = (res.table, res.meta)
        data = healthy_conditions((pd.read_parquet(f"{SOAK_FLIGHTS}/flights.parquet"),
                                   pd.read_parquet(f"{SOAK_FLIGHTS}/flights_meta.parquet")),
                                  test_sets if require(s, "ood_sets", "soak") else None, real, det.n_motors)
        scores = score_conditions(
            det, baselines, data, Normalizer.from_dict(norm_info), int(norm_info["P"]), Context.of_norm(norm_info),
            alarm, mission, confidence, workers,
            progress=lambda c, r: _log(f"{c}: {r['flights']} flights, {r['hours']:.2f} h, {MODEL} "
                                       f"{r['false_alarms']} false alarms, longest run {r['longest_run']}"))
        report = scores.report
        _log(f"scoring time ({workers} threads for the baselines) "
             + ", ".join(f"{k} {v:.1f} s" for k, v in scores.seconds.items()))
        if variants:
            t0 = time.perf_counter()
            report["rule_tradeoff"] = rule_tradeoff(
                lambda a: Detector.load(DETECTOR, alarm=a, streaming=False), variants, data,
                {name: t["table"] for name, t in test_sets.items()},
                healthy_scans={float(det.alarm_config["min_probability"]): scores.shipped_scans}, workers=workers)
            _log(f"alarm-rule trade-off over {len(variants)} variants in {time.perf_counter() - t0:.1f} s")
        worst = worst_case(det, report, data)
        report["worst_case"] = None if worst is None else worst["title"]
        write_json(REPORT, report)
        Path(TABLE).write_text(table_md(report))
        soak_figure(worst, FIGURE)
        a = report["models"][MODEL]["all"]
        _log(f"{MODEL} {a['false_alarms']} false alarms in {a['hours']:.2f} h "
             f"(<= {a['false_alarms_per_hour_upper']:.2f}/h at {100 * confidence:.0f} %)")
    return 0


if __name__ == "__main__":
    run_stage(main)
