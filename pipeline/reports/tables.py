"""reports/tables.md: the thesis's result tables, rebuilt from reports/metrics.json.

The thesis's own numbers (REFERENCE.md section 1) are shown beside ours, marked "thesis": they
come from its own PX4/Gazebo data, not from this dataset.
"""

from __future__ import annotations

from typing import Any, Mapping

THESIS_NAMES = {"logistic_regression": "Logistic", "svm": "SVM", "random_forest": "RF",
                "rotation_forest": "Rotation F.", "mlp": "MLP", "lstm_classifier": "LSTM clf", "lstm_rf": "Ours"}
# Table 3.1 (simulated data): accuracy, precision, recall, F1
THESIS_3_1 = {"Logistic": (0.71, 0.73, 0.63, 0.67), "SVM": (0.71, 0.71, 0.69, 0.70), "RF": (0.76, 0.79, 0.72, 0.75),
              "Rotation F.": (0.81, 0.80, 0.82, 0.81), "MLP": (0.87, 0.81, 0.85, 0.83),
              "LSTM clf": (0.94, 0.91, 0.94, 0.93), "Ours": (0.968, 0.966, 0.972, 0.969)}
THESIS_3_2 = [1.00, 0.99, 0.95, 0.99, 1.00, 0.88, 0.97]  # Ours, per class: no fault, M1..M6
THESIS_3_7 = [2, 3, 3, 4, 3, 2]  # Ours, median detection steps at 50 Hz, M1..M6 (sim)


def _f(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def _order(metrics: Mapping[str, Any]) -> list[str]:
    """Thesis order, then any other model, the detector last."""
    known = [k for k in THESIS_NAMES if k in metrics and k != "lstm_rf"]
    other = sorted(k for k in metrics if k not in THESIS_NAMES)
    return known + other + (["lstm_rf"] if "lstm_rf" in metrics else [])


def _row(cells) -> str:
    return "| " + " | ".join(cells) + " |"


def build_tables(metrics: Mapping[str, Any], title: str = "") -> str:
    models = _order(metrics)
    ok = [m for m in models if metrics[m].get("status", "ok") == "ok"]
    failed = [m for m in models if metrics[m].get("status", "ok") != "ok"]
    n_classes = max((len(metrics[m]["per_class_accuracy"]) for m in ok), default=1)
    motors = list(range(1, n_classes))
    out = [f"# Results{(': ' + title) if title else ''}", "",
           "All numbers are on this run's test flights (70/30 split by flight). Columns marked *thesis* are the "
           "thesis's own results on its own PX4/Gazebo data (REFERENCE.md section 1): a reference for the shape "
           "of the comparison, not the same data.", ""]

    out += ["## Table 3.1: accuracy (balanced), precision, recall, F1 (macro)", "",
            _row(["model", "accuracy", "precision", "recall", "F1", "thesis acc.", "thesis prec.", "thesis rec.",
                  "thesis F1"]), _row(["---"] * 9)]
    for m in ok:
        mm = metrics[m]
        th = THESIS_3_1.get(THESIS_NAMES.get(m, ""), (None,) * 4)
        out.append(_row([m, _f(mm["balanced_accuracy"]), _f(mm["precision"]), _f(mm["recall"]), _f(mm["f1"]),
                         *(_f(x, 3) if x is not None else "-" for x in th)]))

    out += ["", "## Table 3.2: per-class accuracy", "",
            _row(["model", "healthy", *[f"M{i}" for i in motors]]), _row(["---"] * (n_classes + 1))]
    for m in ok:
        out.append(_row([m, *(_f(a, 2) for a in metrics[m]["per_class_accuracy"])]))
    if n_classes == len(THESIS_3_2):
        out.append(_row(["lstm_rf (thesis)", *(f"{a:.2f}" for a in THESIS_3_2)]))

    out += ["", "## Table 3.7: detection delay, 50 Hz steps from onset to the first right window",
            "", "median [lower quartile - upper quartile] (detected / faulty test flights)", "",
            _row(["model", *[f"M{i}" for i in motors], "all"]), _row(["---"] * (len(motors) + 2))]
    for m in ok:
        pm = metrics[m]["detection_delay_steps_per_motor"]
        cells = []
        for i in motors:
            e = pm.get(str(i), {})
            if e.get("median") is None:
                cells.append(f"- ({e.get('detected', 0)}/{e.get('flights', 0)})")
            else:
                cells.append(f"{e['median']:g} [{e['q25']:g}-{e['q75']:g}] ({e['detected']}/{e['flights']})")
        out.append(_row([m, *cells, _f(metrics[m]["detection_delay_steps_median"], 1)]))
    if len(motors) == len(THESIS_3_7):
        out.append(_row(["lstm_rf (thesis)", *(str(x) for x in THESIS_3_7), "-"]))

    out += ["", "## Misclassified healthy windows (per-window verdict, no alarm rule)", "",
            _row(["model", "misclassified healthy runs / healthy hour", "runs", "healthy hours",
                  "missed faulty flights"]),
            _row(["---"] * 5)]
    for m in ok:
        mm = metrics[m]
        out.append(_row([m, _f(mm["misclassified_healthy_runs_per_hour"], 1), str(mm["false_alarm_events"]),
                         _f(mm["healthy_hours"], 4), f"{mm['missed_flights']} / {mm['faulty_flights']}"]))

    out += ["", "## Cost: training and prediction on this machine", "",
            _row(["model", "fit (s)", "fit peak RSS increase (MB)", "predict (ms / 1000 windows)", "parameters",
                  "note"]), _row(["---"] * 6)]
    for m in ok:
        mm = metrics[m]
        out.append(_row([m, _f(mm.get("fit_seconds"), 1), _f(mm.get("fit_peak_rss_increase_mb"), 0),
                         _f(mm.get("predict_ms_per_1000_windows"), 1), _f(mm.get("n_parameters")),
                         str(mm.get("note", "") or "")]))
    if failed:
        out += ["", "## Models that failed", "", _row(["model", "error"]), _row(["---"] * 2)]
        for m in failed:
            out.append(_row([m, str(metrics[m].get("error", "")).replace("|", "/")]))
    return "\n".join(out) + "\n"
