"""The robustness study: which detector choices hold up out of distribution and on the soak.

Each variant of params ``study.variants`` changes one choice of the default pipeline (dotted
keys of params.yaml: ``window.P``, ``window.context``, ``pretrain.hidden_size``, ``alarm.k``,
...) and is one DVC experiment, ``dvc exp run --temp -n study-<variant> -S key=value ...``: the
real stages, with DVC rerunning only what the change touches, the experiment kept in the
repository (``dvc exp show``, ``make exps``) and tracked in MLflow under its name. The study reads
each experiment's reports back (the headline, the generalization and soak reports) and writes
the comparison, reports/study.json and reports/study.md. Run it with ``make study``
(``python -m pipeline.stages.study``); it is not a stage of ``dvc repro``: its result decides
params, it does not feed them.

Everything here is pure (params and reports in, arguments and rows out); the stage script runs
DVC.
"""

from __future__ import annotations

import re
from typing import Any, Mapping

from pipeline.common.errors import ParamError
from pipeline.reports.headline import nested_get

EXP_PREFIX = "study-"
"""DVC experiment names of the study: ``study-<variant>``."""


def _has(params: Mapping[str, Any], dotted: str) -> bool:
    d: Any = params
    for k in dotted.split("."):
        if not isinstance(d, Mapping) or k not in d:
            return False
        d = d[k]
    return True


def _leaves(key: str, value: Any) -> list[tuple[str, Any]]:
    """A mapping value set key by key (``window.context: {error_tau_s: []}`` ->
    ``window.context.error_tau_s=[]``), so each -S names one param."""
    if isinstance(value, Mapping):
        if not value:
            raise ParamError(f"study.variants.{key}", "an empty mapping changes nothing: name the keys it sets")
        return [kv for k, v in value.items() for kv in _leaves(f"{key}.{k}", v)]
    return [(key, value)]


def check_variants(variants: Any, params: Mapping[str, Any]) -> dict[str, list[tuple[str, Any]]]:
    """``study.variants`` as {variant: [(dotted key, value), ...]}: every name usable in a DVC
    experiment name, every key an existing param of params.yaml (a typo would otherwise run the
    default pipeline under the variant's name), and no ``study.*`` key."""
    if not isinstance(variants, Mapping) or not variants:
        raise ParamError("study.variants", "must be a non-empty mapping {name: {dotted.key: value}}")
    out = {}
    for name, overrides in variants.items():
        name = str(name)
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name) or ".." in name or name.endswith((".", ".lock")):
            raise ParamError(f"study.variants.{name}", "a name of letters, digits, '_', '.' or '-' (a DVC experiment "
                                                       "name: no '..', not ending in '.' or '.lock')")
        if overrides is None:
            overrides = {}
        if not isinstance(overrides, Mapping):
            raise ParamError(f"study.variants.{name}", f"must be a mapping {{dotted.key: value}}, got {overrides!r}")
        try:
            leaves = [kv for key, value in overrides.items() for kv in _leaves(str(key), value)]
        except ParamError as exc:
            raise ParamError(f"study.variants.{name}.{exc.name.removeprefix('study.variants.')}", exc.problem) from exc
        for key in [str(k) for k in overrides] + [k for k, _ in leaves]:
            if key.split(".")[0] == "study" or not _has(params, key):
                raise ParamError(f"study.variants.{name}.{key}", "not a param of params.yaml")
        for key, value in leaves:  # every value can be passed to dvc exp run -S, checked before any variant runs
            try:
                _value(value)
            except ParamError as exc:
                raise ParamError(f"study.variants.{name}.{key}", exc.problem) from exc
        out[name] = leaves
    return out


_KEYWORDS = {"null", "true", "false", "inf", "nan", "yes", "no", "on", "off", "none"}
"""Words Hydra or YAML would read as something other than the string: always quoted."""


def _value(v: Any) -> str:
    """A value in the override grammar of ``dvc exp run -S`` (Hydra's)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_value(x) for x in v) + "]"
    if isinstance(v, str):
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", v) and v.lower() not in _KEYWORDS:
            return v
        # quoted: backslashes and quotes escaped, ${ kept literal (Hydra would interpolate it)
        return "'" + v.replace("\\", "\\\\").replace("'", "\\'").replace("${", "\\${") + "'"
    raise ParamError("study.variants", f"cannot pass {v!r} ({type(v).__name__}) to dvc exp run -S")


def exp_run_args(variant: str, leaves: list[tuple[str, Any]], model_name: str | None = None) -> list[str]:
    """The ``dvc exp run`` arguments of one variant: a temporary copy of the workspace (the
    workspace and its params stay as they are), the experiment's name, its params. With
    ``model_name`` (params ``track.model_name``) the variant registers its model under
    ``<model_name>-study`` unless it sets ``track.model_name`` itself: a study variant is never
    a challenger of the shipped detector's champion."""
    args = ["exp", "run", "--temp", "-n", EXP_PREFIX + variant]
    if model_name and "track.model_name" not in {k for k, _ in leaves}:
        leaves = [*leaves, ("track.model_name", f"{model_name}-study")]
    for key, value in leaves:
        args += ["-S", f"{key}={_value(value)}"]
    return args


def study_row(headline: Mapping[str, Any], generalization: Mapping[str, Any] | None,
              soak: Mapping[str, Any] | None, model: str = "lstm_rf") -> dict:
    """One variant's row from its experiment's reports: the headline numbers (reports/headline.json:
    test split, fresh flights, ood mean, right motor, delay, soak, latency) and what the headline
    does not hold: the worst ood set (reports/generalization.json) and the soak's longest run of
    windows naming one motor (reports/soak.json), the margin to the alarm rule's k."""
    ood = [nested_get(s, "models", model, "balanced_accuracy") for s in (nested_get(generalization, "ood") or {}).values()]
    ood = [x for x in ood if x is not None]
    test, mean = headline.get("bacc_test"), headline.get("bacc_ood")
    return {**{k: headline.get(k) for k in ("bacc_test", "bacc_fresh", "bacc_ood", "right_motor", "delay_ms",
                                         "fa_per_h", "real_fa", "soak_fa", "soak_h", "p50_us")},
            "drop": None if test is None or mean is None else test - mean,
            "ood_worst": min(ood) if ood else None,
            "soak_longest_run": nested_get(soak, "models", model, "all", "longest_run"),
            "k": nested_get(soak, "alarm", "k")}


def table_md(rows: Mapping[str, Mapping[str, Any]], variants: Mapping[str, list], errors: Mapping[str, str]) -> str:
    """reports/study.md: one row per variant (its change, its experiment), then the failed ones."""
    f = lambda v, d=3: "n/a" if v is None else f"{v:.{d}f}"
    lines = ["## Robustness study: one choice changed per variant (each a DVC experiment, `dvc exp show`)", "",
             "| variant | change | test bal. acc. | fresh | ood mean | drop | ood worst | right motor | delay (ms) "
             "| real logs with alarm | soak false alarms (h) | soak longest run (k) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        change = ", ".join(f"{k}={_value(v)}" for k, v in variants.get(name, [])) or "(the default)"
        soak = "n/a" if r["soak_fa"] is None else f"{r['soak_fa']} ({f(r['soak_h'], 2)} h)"
        run = "n/a" if r["soak_longest_run"] is None else f"{r['soak_longest_run']} ({r['k']})"
        lines.append(f"| {name} | {change} | {f(r['bacc_test'])} | {f(r['bacc_fresh'])} | {f(r['bacc_ood'])} | "
                     f"{f(r['drop'])} | {f(r['ood_worst'])} | {f(r['right_motor'], 2)} | {f(r['delay_ms'], 0)} | "
                     f"{'n/a' if r['real_fa'] is None else r['real_fa']} | {soak} | {run} |")
    if errors:
        lines += ["", "Variants that did not run:", ""] + [f"- {name}: {msg}" for name, msg in errors.items()]
    return "\n".join(lines) + "\n"
