"""DVC stage ``export``: models/detector.npz, the numpy-only detector, checked against the reference."""

from __future__ import annotations

import sys

import numpy as np

from pipeline.common.io import read_json, run_stage, save_npz, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.evaluation.alarm import alarm_block
from pipeline.models.export import export_detector
from pipeline.models.hybrid import LstmForestDetector
from pipeline.models.lstm import LstmForecaster
from pipeline.prep.windowing import Context, Normalizer

WINDOWS, NORM = "data/processed/windows.npz", "data/processed/norm.json"
OUT, SAMPLE, REPORT = "models/detector.npz", "models/profile_windows.npz", "reports/export.json"


def main() -> int:
    params = load_params()
    p = check_keys(block(params, "export"), ["parity_windows", "profile_windows", "compress", "seed"], "export")
    with stage_timer("export"):
        norm_info = read_json(NORM)
        norm = Normalizer.from_dict(norm_info)
        ctx = Context.of_norm(norm_info)
        d = np.load(WINDOWS)
        det = LstmForestDetector.load("models/detector", LstmForecaster.load("models/forecaster"))
        airframe = require(block(params, "simulate"), "airframe", "simulate")
        n = int(require(p, "parity_windows", "export"))
        summary = export_detector(det, norm, int(norm_info["P"]), str(airframe), int(norm_info["n_classes"]) - 1, OUT,
                                  alarm=alarm_block(params), check_windows=d["test_X"][:n],
                                  compress=bool(require(p, "compress", "export")), context=ctx,
                                  check_context=d["test_C"][:n] if "test_C" in d else None)
        # Labelled raw test windows for `hexfdi profile` (the latency by class heatmap).
        m = int(require(p, "profile_windows", "export"))
        rng = np.random.default_rng(int(require(p, "seed", "export")))
        idx = np.sort(rng.choice(len(d["test_y"]), size=min(m, len(d["test_y"])), replace=False))
        extra = {"context": d["test_C"][idx]} if ctx.n_features else {}
        save_npz(SAMPLE, windows=norm.inverse(d["test_X"][idx]), labels=d["test_y"][idx], **extra)
        write_json(REPORT, summary)
        print(f"export: {OUT} {summary['bytes']} bytes, {summary['n_parameters']} parameters, parity on "
              f"{summary.get('parity_windows')} windows: max |dp| {summary.get('parity_max_abs_proba_diff')}, "
              f"class agreement {summary.get('parity_class_agreement')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
