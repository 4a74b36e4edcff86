"""The headline numbers of a pipeline result: ``reports/headline.json``, DVC's one metrics file.

Fifteen flat numbers: twelve of the detector (``lstm_rf``), read from the detailed reports, and three
of the closed loop (reports/recovery.json: survival on the hexa's complete stops with hexfdi in the
loop, with nobody telling the controller, and with the 0 ms oracle). The units are in
the key names (``_ms``, ``_us``, ``_per_h``, ``_h`` hours, ``_bytes``); rates and accuracies are fractions in
[0, 1]; ``fa`` is false alarms. A number its report does not have (no ood sets, say) is None
(JSON null, which DVC leaves out of its tables). The detector's keys are short so that ``dvc exp show``
with them and the changed params fits a 200-column terminal (the three ``surv_*`` keys would not fit:
``make exps`` drops them; ``dvc metrics show`` and MLflow's ``headline.*`` show all fifteen):

    dvc exp show --no-pager --only-changed --keep '^(?!hexfdi_runtime$|surv_)[^./]*_[^./]*$' --drop '.*/|hexfdi_runtime|Created|surv_'

(tests/test_headline_e2e.py measures it on two experiments with one changed param; each more
changed param adds its name's width). The default ``dvc exp show`` cannot fit: DVC
always shows every param of params.yaml (about 180) and the hash of every stage dependency,
several thousand characters wide, and collapses what does not fit into "…".
``--only-changed`` leaves the params and metrics that differ between the experiments shown;
``--keep`` protects the detector's headline columns, the only ones whose names have an underscore
and neither a dot (params: ``fit.n_estimators``) nor a slash (dependencies: ``models/detector``),
save the dependency ``hexfdi_runtime`` (the runtime package, a folder at the top) and the closed
loop's ``surv_*``; ``--drop`` removes the dependency hashes (paths with a slash, and
``hexfdi_runtime``), the creation time and ``surv_*``.

| key | what | from |
|---|---|---|
| ``bal_acc_test`` | balanced accuracy on the test flights of the split | metrics.json |
| ``bal_acc_fresh`` | balanced accuracy on fresh flights of the training settings | generalization.json |
| ``bal_acc_ood`` | balanced accuracy, mean over the out-of-distribution sets | generalization.json |
| ``right_motor`` | fraction of faulty test flights whose alarm names the failed motor (alarm rule) | metrics.json |
| ``fa_per_h`` | alarm-rule false alarms per healthy flight hour, test flights | metrics.json |
| ``delay_ms`` | alarm-rule detection delay after the onset, median over detected flights, ms | metrics.json |
| ``real_fa`` | real healthy logs on which the runtime raised an alarm (each one false) | generalization.json |
| ``soak_fa`` | the runtime's alarm events on every soak condition (healthy flight: each one false) | soak.json |
| ``soak_h`` | the soak's healthy flight hours, every condition | soak.json |
| ``p50_us`` | streaming runtime latency per 50 Hz step, median, microseconds | latency.json |
| ``speedup_x`` | the reference path's (torch + sklearn) p50 over the streaming runtime's p50, times | latency.json |
| ``npz_bytes`` | size of ``models/detector.npz``, bytes | export.json |
| ``surv_hexfdi`` | closed loop, hexa complete stops: survival rate with the runtime's alarm telling the controller | recovery.json |
| ``surv_none`` | the same flights with nobody telling the controller | recovery.json |
| ``surv_oracle0`` | the same flights with the right motor told at the onset | recovery.json |
"""

from __future__ import annotations

from typing import Any, Mapping

MODEL = "lstm_rf"
"""The detector's name in the reports."""

DETECTOR_KEYS = ("bal_acc_test", "bal_acc_fresh", "bal_acc_ood", "right_motor", "fa_per_h", "delay_ms", "real_fa",
                 "soak_fa", "soak_h", "p50_us", "speedup_x", "npz_bytes")
"""The detector's keys: the columns ``make exps`` shows (:data:`EXP_SHOW_ARGS`)."""
CLOSED_LOOP_KEYS = ("surv_hexfdi", "surv_none", "surv_oracle0")
"""The closed loop's keys (reports/recovery.json), left out of ``make exps`` (200 columns)."""
HEADLINE_KEYS = DETECTOR_KEYS + CLOSED_LOOP_KEYS
"""Every key of the headline, always present (None when its report lacks the number)."""

EXP_SHOW_ARGS = ("--no-pager", "--only-changed", "--keep", "^(?!hexfdi_runtime$|surv_)[^./]*_[^./]*$",
                 "--drop", ".*/|hexfdi_runtime|Created|surv_")
"""The arguments of ``dvc exp show`` that fit the experiments into 200 columns (module docstring)."""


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
    export.json, soak.json and recovery.json (as loaded; a missing report is None). Rounded for reading: accuracies and rates
    to 4 decimals, ``fa_per_h``, ``p50_us`` and ``speedup_x`` to 2, ``delay_ms`` to 1 (the exact
    values stay in the reports). Pure: reads nothing, writes nothing."""
    gen, lat, exp = generalization or {}, latency or {}, export or {}
    rule = nested_get(metrics, model, "alarm_rule") or {}
    faulty, correct = _num(rule.get("faulty_flights")), _num(rule.get("correct_flights"))
    real = nested_get(gen, "real_logs")
    p50_ms = _num(nested_get(lat, "models", "runtime_streaming", "p50_ms"))
    out = {
        "bal_acc_test": _num(nested_get(metrics, model, "balanced_accuracy"), 4),
        "bal_acc_fresh": _num(nested_get(gen, "in_distribution_fresh", model, "balanced_accuracy"), 4),
        "bal_acc_ood": _num(nested_get(gen, "ood_mean", model, "balanced_accuracy"), 4),
        "right_motor": None if not faulty or correct is None else round(correct / faulty, 4),
        "fa_per_h": _num(rule.get("false_alarms_per_hour"), 2),
        "delay_ms": _num(rule.get("detection_delay_ms_median"), 1),
        "real_fa": _num(nested_get(real, "false_alarm_flights")),
        "soak_fa": _num(nested_get(soak, "models", model, "all", "false_alarms")),
        "soak_h": _num(nested_get(soak, "models", model, "all", "hours"), 2),
        "p50_us": None if p50_ms is None else round(p50_ms * 1000.0, 2),
        "speedup_x": _num(nested_get(lat, "speedup_p50_reference_over_runtime_streaming"), 2),
        "npz_bytes": _num(nested_get(exp, "bytes")),
        "surv_hexfdi": _num(nested_get(recovery, "headline", "survival_hexfdi"), 4),
        "surv_none": _num(nested_get(recovery, "headline", "survival_none"), 4),
        "surv_oracle0": _num(nested_get(recovery, "headline", "survival_oracle_0"), 4),
    }
    assert tuple(out) == HEADLINE_KEYS
    return out
