"""DVC stage ``profile``: per-window latency of the runtime, the reference path and every baseline."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.evaluation.profiling import single_thread

single_thread()  # before numpy/torch spin up their thread pools

import numpy as np  # noqa: E402

from hexfdi_runtime import Detector  # noqa: E402
from pipeline.common.io import read_json, run_stage, stage_timer, write_json  # noqa: E402
from pipeline.common.params import block, check_keys, load_params, require  # noqa: E402
from pipeline.evaluation.profiling import latency_table, profile  # noqa: E402
from pipeline.models.baselines import load_saved
from pipeline.prep.windowing import Normalizer  # noqa: E402

MODEL, SAMPLE, NORM = "models/detector.npz", "models/profile_windows.npz", "data/processed/norm.json"
OUT, TABLE, FIGURE = "reports/latency.json", "reports/latency.md", "reports/latency_by_class.png"


def one_thread(model):
    """Per-window timing is single-threaded (as the thesis measured): joblib's n_jobs > 1 would
    pay a thread pool per window."""
    for obj in [model, *vars(model).values()]:
        if hasattr(obj, "n_jobs"):
            try:
                obj.n_jobs = 1
            except AttributeError:
                pass
    return model


def main() -> int:
    p = check_keys(block(load_params(), "profile"), ["windows", "baselines", "baseline_windows"], "profile")
    with stage_timer("profile"):
        import torch

        torch.set_num_threads(1)
        from pipeline.models.hybrid import LstmForestDetector
        from pipeline.models.lstm import LstmForecaster

        det = Detector.load(MODEL)
        s = np.load(SAMPLE)
        n = int(require(p, "windows", "profile"))
        windows, labels = s["windows"][:n], s["labels"][:n]
        context = s["context"][:n] if "context" in s else None
        norm = Normalizer.from_dict(read_json(NORM))
        ref = one_thread(LstmForestDetector.load("models/detector", LstmForecaster.load("models/forecaster")))
        one_thread(ref.forest_)
        others = {"reference": lambda w, c=None: ref.predict_proba(norm.transform(w), c)}
        for path in sorted(Path("models/baselines").glob("*.joblib")) if require(p, "baselines", "profile") else []:
            model = one_thread(load_saved(path))
            others[path.stem] = (lambda m: (lambda w, c=None: m.predict_proba(norm.transform(w))))(model)
        nb = int(require(p, "baseline_windows", "profile"))
        report = profile(det, windows, labels, others, context=context,
                         others_windows={name: nb for name in others if name != "reference"})
        write_json(OUT, report)
        Path(TABLE).write_text(latency_table(report))
        from pipeline.reports.figures import latency_figure

        latency_figure(report["by_class_ms"]["runtime"], FIGURE)
        rt, rf = report["models"]["runtime_streaming"], report["models"]["reference"]
        print(f"profile: runtime streaming p50 {rt['p50_ms'] * 1e3:.1f} us, reference p50 {rf['p50_ms'] * 1e3:.1f} us "
              f"({report['speedup_p50_reference_over_runtime_streaming']:.1f}x)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
