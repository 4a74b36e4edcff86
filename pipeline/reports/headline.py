"""The headline numbers of a pipeline result: ``reports/headline.json``, DVC's one metrics file.

Fourteen flat numbers: eleven of the detector (``lstm_rf``), read from the detailed reports, and three
of the closed loop (reports/recovery.json: survival on the hexa's complete stops with hexfdi in the
loop, with nobody telling the controller, and with the 0 ms oracle). The units are in
the key names (``_ms``, ``_us``, ``_per_h``, ``_h`` hours, ``_bytes``); rates and accuracies are fractions in
[0, 1]; ``bacc`` is balanced accuracy, ``fa`` false alarms. A number its report does not have (no ood
sets, say) is None (JSON null, which DVC leaves out of its tables).

The keys are short so that ``dvc metrics show`` (one row: the path, then one column per key, each as
wide as the wider of its key plus 2 and its value; :func:`metrics_show_width`) fits a 200-column
terminal (196 on the default run). The streaming runtime's speed-up over the reference path is not a
headline number: it is ``p50_us`` against the reference's p50 (reports/latency.json keeps both).
``make exps`` (:mod:`pipeline.reports.exps`) shows the DVC experiments side by side on these numbers
and the params that differ, one row per number.

| key | what | from |
|---|---|---|
| ``bacc_test`` | balanced accuracy on the test flights of the split | metrics.json |
| ``bacc_fresh`` | balanced accuracy on fresh flights of the training settings | generalization.json |
| ``bacc_ood`` | balanced accuracy, mean over the out-of-distribution sets | generalization.json |
| ``right_motor`` | fraction of faulty test flights whose alarm names the failed motor (alarm rule) | metrics.json |
| ``fa_per_h`` | alarm-rule false alarms per healthy flight hour, test flights | metrics.json |
| ``delay_ms`` | alarm-rule detection delay after the onset, median over detected flights, ms | metrics.json |
| ``real_fa`` | real healthy logs on which the runtime raised an alarm (each one false) | generalization.json |
| ``soak_fa`` | the runtime's alarm events on every soak condition (healthy flight: each one false) | soak.json |
| ``soak_h`` | the soak's healthy flight hours, every condition | soak.json |
| ``p50_us`` | streaming runtime latency per 50 Hz step, median, microseconds | latency.json |
| ``npz_bytes`` | size of ``models/detector.npz``, bytes | export.json |
| ``surv_hexfdi`` | closed loop, hexa complete stops: survival rate with the runtime's alarm telling the controller | recovery.json |
| ``surv_none`` | the same flights with nobody telling the controller | recovery.json |
| ``surv_oracle0`` | the same flights with the right motor told at the onset | recovery.json |
"""

from __future__ import annotations

from typing import Any, Mapping

MODEL = "lstm_rf"
"""The detector's name in the reports."""

DETECTOR_KEYS = ("bacc_test", "bacc_fresh", "bacc_ood", "right_motor", "fa_per_h", "delay_ms", "real_fa", "soak_fa",
                 "soak_h", "p50_us", "npz_bytes")
"""The detector's keys."""
CLOSED_LOOP_KEYS = ("surv_hexfdi", "surv_none", "surv_oracle0")
"""The closed loop's keys (reports/recovery.json)."""
HEADLINE_KEYS = DETECTOR_KEYS + CLOSED_LOOP_KEYS
"""Every key of the headline, always present (None when its report lacks the number)."""

DECIMALS: dict[str, int | None] = {
    "bacc_test": 4, "bacc_fresh": 4, "bacc_ood": 4, "right_motor": 4, "fa_per_h": 2, "delay_ms": 1, "real_fa": None,
    "soak_fa": None, "soak_h": 2, "p50_us": 2, "npz_bytes": None, "surv_hexfdi": 4, "surv_none": 4, "surv_oracle0": 4}
"""Each key's decimals in reports/headline.json (None: a count, an int); the exact values stay in the reports."""

METRICS_FILE = "reports/headline.json"
"""The headline's path, the first column of ``dvc metrics show``."""
METRICS_SHOW_COLUMNS = 200
"""The terminal width ``dvc metrics show`` must fit (characters)."""


def metrics_show_width(values: Mapping[str, Any], path: str = METRICS_FILE) -> int:
    """The width in characters of the widest line ``dvc metrics show`` (DVC 3.67) prints for one
    metrics file holding ``values``: tabulate's plain table of a ``Path`` column and one column per
    key (sorted), each column as wide as its widest cell with the header counted 2 wider, columns
    joined by 2 spaces, lines without trailing blanks; a float is printed rounded to 5 decimals,
    a None is left out. Pure."""
    shown = {k: v for k, v in values.items() if v is not None}
    header = ["Path", *sorted(shown)]
    row = [path, *(str(round(shown[k], 5) if isinstance(shown[k], float) else shown[k]) for k in sorted(shown))]
    widths = [max(len(h) + 2, len(c)) for h, c in zip(header, row)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()
    return max(len(line(header)), len(line(row)))


def nested_get(d: Any, *path: str) -> Any:
    """``d[path[0]][path[1]]...`` of a report read from JSON; None where a key (or a mapping) is missing."""
    for k in path:
        if not isinstance(d, Mapping) or k not in d:
            return None
        d = d[k]
    return d


def _num(x: Any, digits: int | None = None) -> float | int | None:
    """A finite number (rounded to ``digits`` decimals if given), else None; ints stay ints."""
    if x is None or isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    if isinstance(x, int):
        return x
    if x != x or x in (float("inf"), float("-inf")):
        return None
    return round(float(x), digits) if digits is not None else float(x)


def headline(metrics: Mapping[str, Any], generalization: Mapping[str, Any] | None = None,
             latency: Mapping[str, Any] | None = None, export: Mapping[str, Any] | None = None,
             model: str = MODEL, soak: Mapping[str, Any] | None = None,
             recovery: Mapping[str, Any] | None = None) -> dict[str, float | int | None]:
    """The headline of one result from reports/metrics.json, generalization.json, latency.json,
    export.json, soak.json and recovery.json (as loaded; a missing report is None), rounded for reading
    to :data:`DECIMALS`. Pure: reads nothing, writes nothing."""
    gen, lat, exp = generalization or {}, latency or {}, export or {}
    rule = nested_get(metrics, model, "alarm_rule") or {}
    faulty, correct = _num(rule.get("faulty_flights")), _num(rule.get("correct_flights"))
    real = nested_get(gen, "real_logs")
    p50_ms = _num(nested_get(lat, "models", "runtime_streaming", "p50_ms"))
    out = {
        "bacc_test": nested_get(metrics, model, "balanced_accuracy"),
        "bacc_fresh": nested_get(gen, "in_distribution_fresh", model, "balanced_accuracy"),
        "bacc_ood": nested_get(gen, "ood_mean", model, "balanced_accuracy"),
        "right_motor": None if not faulty or correct is None else correct / faulty,
        "fa_per_h": rule.get("false_alarms_per_hour"),
        "delay_ms": rule.get("detection_delay_ms_median"),
        "real_fa": nested_get(real, "false_alarm_flights"),
        "soak_fa": nested_get(soak, "models", model, "all", "false_alarms"),
        "soak_h": nested_get(soak, "models", model, "all", "hours"),
        "p50_us": None if p50_ms is None else p50_ms * 1000.0,
        "npz_bytes": nested_get(exp, "bytes"),
        "surv_hexfdi": nested_get(recovery, "headline", "survival_hexfdi"),
        "surv_none": nested_get(recovery, "headline", "survival_none"),
        "surv_oracle0": nested_get(recovery, "headline", "survival_oracle_0"),
    }
    out = {k: _num(v, DECIMALS[k]) for k, v in out.items()}
    assert tuple(out) == HEADLINE_KEYS
    return out
