"""``python -m pipeline.stages.study``: the robustness study (see :mod:`pipeline.study`).

Reads the pipeline's validated flights, split and simulated test sets (run ``dvc repro`` first), trains every variant of
params ``study.variants`` and writes reports/study.json and reports/study.md. Not a DVC stage:
it takes about a minute per trained variant, and its result decides params, it does not feed them.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pandas as pd

from pipeline.errors import ParamError
from pipeline.io import run_stage, write_json
from pipeline.params import block, load_params, require
from pipeline.generalization import load_test_sets
from pipeline.study import apply_overrides, real_log_scores, score_variant, summarize, train_variant

REPORT, TABLE = "reports/study.json", "reports/study.md"


def real_cell(r: dict | None) -> str:
    if not r:
        return "n/a"
    return f"{r['false_alarm_flights']} in {r['airborne_minutes']:.1f} min / {r['longest_run']} ({r['k']})"


def _real_logs(params) -> pd.DataFrame | None:
    """The real healthy flights of ``generalize.real_logs`` whose motor count is the airframe's."""
    from pipeline.ingest import ingest_paths
    from pipeline.sim.airframes import airframe_from_params

    path = require(block(params, "generalize"), "real_logs", "generalize")
    if not path:
        return None
    res = ingest_paths([path], block(params, "ingest"))
    af = require(block(params, "simulate"), "airframe", "simulate")
    n_motors = airframe_from_params(af, block(params, "airframes")).n_motors
    keep = res.meta.loc[pd.to_numeric(res.meta["n_motors"], errors="coerce") == n_motors, "flight_id"].astype(str)
    table = res.table[res.table["flight_id"].astype(str).isin(set(keep))]
    return table if len(table) else None


def table_md(rows: dict, variants: dict) -> str:
    f = lambda v, d=3: "n/a" if v is None else f"{v:.{d}f}"
    lines = ["## Robustness study: one choice changed per variant", "",
             "| variant | change | in-dist. bal. acc. | in-dist. fresh | ood mean | drop | ood worst | ood right motor "
             "| ood delay (steps) | ood false alarms/h | real logs: alarms / longest run (k) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        change = ", ".join(f"{k}={v}" for k, v in (variants.get(name) or {}).items()) or "(the default)"
        lines.append(f"| {name} | {change} | {f(r['in_distribution_balanced_accuracy'])} | "
                     f"{f(r.get('in_distribution_fresh_balanced_accuracy'))} | "
                     f"{f(r['ood_mean_balanced_accuracy'])} | {f(r['drop'])} | {f(r['ood_worst_balanced_accuracy'])} | "
                     f"{f(r['ood_mean_right_motor_rate'], 2)} | {f(r['ood_mean_delay_steps'], 1)} | "
                     f"{f(r['ood_mean_false_alarms_per_hour'], 1)} | {real_cell(r.get('real_logs'))} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    params = load_params()
    variants = require(block(params, "study"), "variants", "study")
    if not isinstance(variants, dict):
        raise ParamError("study.variants", "must be a mapping {name: {dotted.key: value}}")
    table = pd.read_parquet("data/interim/valid.parquet")
    splits = pd.read_csv("data/processed/splits.csv")
    train_ids = splits.loc[splits["split"] == "train", "flight_id"].astype(str).tolist()
    test_ids = set(splits.loc[splits["split"] == "test", "flight_id"].astype(str))
    n_classes = int(table["label"].max()) + 1
    t0 = time.perf_counter()
    sets = {"in_distribution": table[table["flight_id"].astype(str).isin(test_ids)]}
    sets.update({name: t["table"] for name, t in load_test_sets("data/test_sets").items()})
    real = _real_logs(params)
    print(f"study: {len(sets) - 1} test sets read in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    scores, models, real_scores = {}, {}, {}
    for name, overrides in variants.items():
        p = apply_overrides(params, overrides or {}, str(name))
        key = json.dumps({k: v for k, v in (overrides or {}).items() if not k.startswith("alarm.")}, sort_keys=True)
        t1 = time.perf_counter()
        if key not in models:
            models[key] = train_variant(p, table, train_ids, seed=int(require(p["fit"], "seed", "fit")))
        det, norm, P, ctx = models[key]
        scores[str(name)] = score_variant(det, norm, P, sets, n_classes, p["alarm"], ctx)
        if real is not None:
            real_scores[str(name)] = real_log_scores(det, norm, P, real, p["alarm"], ctx)
        s = summarize({name: scores[str(name)]})[name]
        print(f"study: {name}: in-dist {s['in_distribution_balanced_accuracy']:.4f}, ood mean "
              f"{s['ood_mean_balanced_accuracy']:.4f} ({time.perf_counter() - t1:.0f} s)", file=sys.stderr)
    rows = summarize(scores)
    for name, r in real_scores.items():
        rows[name]["real_logs"] = r
    write_json(REPORT, {"variants": variants, "summary": rows, "scores": scores})
    Path(TABLE).write_text(table_md(rows, variants))
    return 0


if __name__ == "__main__":
    run_stage(main)
