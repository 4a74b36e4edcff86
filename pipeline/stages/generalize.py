"""DVC stage ``generalize``: the detector and every baseline on out-of-distribution test sets.

Each set of params ``generalize.sets`` -- simulated by the ``simulate_tests`` stage (``flights``
flights cycling healthy, motor 1, ..., N; seed ``generalize.seed``, never the training seed) with
one setting shifted -- is windowed with the training P, normaliser and flight context, and scored
like the in-distribution test set. The real healthy logs
(``generalize.real_logs``, airborne parts) give the exported runtime's false alarms per flight hour
when their motor count matches the detector's. ``generalize.in_distribution_flights`` more
flights of the training settings themselves (same seed as the ood sets, so its first flights are
their unshifted twins) give an in-distribution figure that does not hang on the 30 % test split.
Writes reports/generalization.json and a markdown table reports/generalization.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from pipeline.common.io import read_json, run_stage, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.evaluation.alarm import alarm_block
from pipeline.evaluation.generalization import FRESH, GENERALIZE_KEYS, load_test_sets
from pipeline.evaluation.generalization_scores import evaluate_windows, ood_mean, real_log_false_alarms
from pipeline.models.baselines import load_saved
from pipeline.prep.windowing import Context, Normalizer, Windows, make_windows

WINDOWS, NORM, BASELINES = "data/processed/windows.npz", "data/processed/norm.json", "models/baselines"
TEST_SETS = "data/test_sets"      # the simulate_tests stage
DETECTOR, REPORT, TABLE = "models/detector.npz", "reports/generalization.json", "reports/generalization.md"
IN_DIST = "in_distribution"


def _score_models(det, baselines: dict, X_raw: np.ndarray, C: np.ndarray, norm: Normalizer, y, flight, step,
                  n_classes, alarm):
    """{model: metrics} on raw windows X_raw (n, L, 6) rad/s with their flight context C (n, c)."""
    out = {}
    proba = det.predict_proba(X_raw, context=C if det.n_context else None) if len(X_raw) else np.zeros((0, n_classes))
    k = np.argmax(proba, axis=1)
    out["lstm_rf"] = evaluate_windows(y, det.classes_[k], proba[np.arange(len(k)), k], flight, step, n_classes, alarm)
    Xn = norm.transform(X_raw)
    for name, model in baselines.items():
        try:
            pred = np.asarray(model.predict(Xn)).astype(int)
            out[name] = evaluate_windows(y, pred, np.ones(len(pred)), flight, step, n_classes, alarm)
        except Exception as exc:  # a failing baseline is reported, the others go on
            out[name] = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    return out


def _fmt(v, pct: bool = False, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    return f"{100 * v:.0f} %" if pct else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def table_md(report: dict) -> str:
    sets = [IN_DIST] + ([FRESH] if FRESH in report else []) + list(report["ood"]) + ["ood_mean"]
    lines = ["## Generalization: balanced accuracy / right-motor flights / median delay (steps) / false alarms per hour",
             "", "| model | " + " | ".join(sets) + " |", "|---" * (len(sets) + 1) + "|"]
    models = list(report[IN_DIST])
    for m in models:
        cells = []
        for s in sets:
            r = report["ood_mean"].get(m) if s == "ood_mean" else (report[s] if s in (IN_DIST, FRESH)
                                                                   else report["ood"][s]["models"]).get(m, {})
            if not r or "balanced_accuracy" not in r:
                cells.append("failed" if r else "n/a")
                continue
            cells.append(f"{_fmt(r['balanced_accuracy'])} / {_fmt(r.get('right_motor_rate'), True)} / "
                         f"{_fmt(r.get('detection_delay_steps_median'), digits=1)} / "
                         f"{_fmt(r.get('false_alarms_per_hour'), digits=1)}")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += ["", "Shifts: " + "; ".join(f"**{k}**: {', '.join(v['changed'])}" for k, v in report["ood"].items()), ""]
    real = report.get("real_logs") or {}
    if real.get("airborne_hours"):
        lines.append(f"Real healthy logs ({real['source']}): lstm_rf runtime {real['false_alarm_flights']} false "
                     f"alarms in {real['airborne_hours'] * 60:.1f} airborne minutes "
                     f"({_fmt(real['false_alarms_per_hour'])} per hour).")
    else:
        why = "; ".join(sorted({r["reason"] for r in real.get("refused", [])})) or "no airborne flight"
        lines.append(f"Real healthy logs ({real.get('source')}): not scored -- {why}.")
    drop = report.get("lstm_rf_drop")
    if drop is not None:
        lines.append(f"\nlstm_rf: in-distribution {_fmt(report[IN_DIST]['lstm_rf']['balanced_accuracy'])}, "
                     f"ood mean {_fmt(report['ood_mean']['lstm_rf']['balanced_accuracy'])}, drop {drop:.3f}.")
    if report.get("lstm_rf_drop_fresh") is not None:
        lines.append(f"On {report['in_distribution_fresh_flights']} fresh flights of the training settings "
                     f"(`{FRESH}`): {_fmt(report[FRESH]['lstm_rf']['balanced_accuracy'])}, drop to the ood mean "
                     f"{report['lstm_rf_drop_fresh']:.3f}.")
    return "\n".join(lines) + "\n"


def main() -> int:
    params = load_params()
    g = check_keys(block(params, "generalize"), GENERALIZE_KEYS, "generalize")
    alarm = alarm_block(params)
    with stage_timer("generalize"):
        from hexfdi_runtime import Detector

        det = Detector.load(DETECTOR)
        norm_info = read_json(NORM)
        norm, P, n_classes = Normalizer.from_dict(norm_info), int(norm_info["P"]), int(norm_info["n_classes"])
        ctx = Context.of_norm(norm_info)
        baselines = {p.stem: load_saved(p) for p in sorted(Path(BASELINES).glob("*.joblib"))}
        d = np.load(WINDOWS)
        report: dict = {"alarm": alarm, "P": P, "ood": {}}
        report[IN_DIST] = _score_models(det, baselines, norm.inverse(d["test_X"]), Windows.from_npz(d, "test").C, norm,
                                        d["test_y"], d["test_flight"], d["test_step"], n_classes, alarm)
        for name, s in load_test_sets(TEST_SETS).items():
            w = make_windows(s["table"], s["meta"]["flight_id"].tolist(), P, ctx)
            scores = _score_models(det, baselines, w.X, w.C, norm, w.y, w.flight, w.step, n_classes, alarm)
            if name == FRESH:
                report[FRESH], report["in_distribution_fresh_flights"] = scores, s["flights"]
            else:
                report["ood"][name] = {"changed": s["changed"], "flights": s["flights"], "windows": int(len(w)),
                                       "note": s["note"], "models": scores}
            print(f"generalize: {name} ({', '.join(s['changed']) or 'the training settings'}): lstm_rf balanced "
                  f"accuracy {scores['lstm_rf']['balanced_accuracy']:.4f}", file=sys.stderr)
        mean = {}
        for m in report[IN_DIST]:
            vals = [s["models"].get(m, {}) for s in report["ood"].values()]
            vals = [v for v in vals if "balanced_accuracy" in v]
            if vals:
                mean[m] = ood_mean(vals)
        report["ood_mean"] = mean
        ind, ood = report[IN_DIST]["lstm_rf"]["balanced_accuracy"], mean.get("lstm_rf", {}).get("balanced_accuracy")
        report["lstm_rf_drop"] = None if ood is None else float(ind - ood)
        if FRESH in report:
            fresh = report[FRESH]["lstm_rf"]["balanced_accuracy"]
            report["lstm_rf_drop_fresh"] = None if ood is None or fresh is None else float(fresh - ood)
        real_dir = require(g, "real_logs", "generalize")
        if real_dir:
            from pipeline.prep.ingest import ingest_paths

            res = ingest_paths([real_dir], block(params, "ingest"))
            real = real_log_false_alarms(det, res.table, res.meta)
            real["source"] = str(real_dir)
            real["quarantined"] = res.quarantine
            report["real_logs"] = real
        write_json(REPORT, report)
        Path(TABLE).write_text(table_md(report))
    return 0


if __name__ == "__main__":
    run_stage(main)
