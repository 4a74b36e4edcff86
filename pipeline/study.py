"""The robustness study: which detector choices hold up out of distribution.

Each variant changes one choice of the default pipeline (params ``study.variants``: dotted
overrides of ``window.P``, ``window.inputs``, ``window.context``, ``pretrain.hidden_size``, ``augment.train_level`` / ``train_copies``,
``alarm.k``, ...), is trained on the pipeline's validated flights with the pipeline's split, and is
scored on the in-distribution test flights, the fresh in-distribution set and every ood set of
``generalize.sets`` (as the ``simulate_tests`` stage simulated them), and on the real healthy logs
when their motor count is the airframe's. The table it writes (reports/study.md, reports/study.json) is the
comparison that decided the defaults; run it with ``python -m pipeline.stages.study`` (about a
minute per trained variant here), it is not part of ``dvc repro``.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import numpy as np
import pandas as pd

from pipeline.augment import channel_sigma, class_weights, noisy_windows, sample_weights
from pipeline.errors import ParamError
from pipeline.generalization import FRESH
from pipeline.generalization_scores import evaluate_windows
from pipeline.windowing import Context, Normalizer, make_windows, normalize_windows

STUDY_KEYS = {"window.P", "window.inputs", "window.context", "alarm.min_probability", "pretrain.hidden_size", "pretrain.max_epochs", "augment.train_level",
              "augment.train_copies", "alarm.k", "fit.max_depth", "fit.min_samples_leaf"}


def apply_overrides(params: Mapping[str, Any], overrides: Mapping[str, Any], name: str) -> dict:
    """params with dotted ``overrides`` applied (only :data:`STUDY_KEYS`)."""
    out = copy.deepcopy(dict(params))
    for key, value in overrides.items():
        if key not in STUDY_KEYS:
            raise ParamError(f"study.variants.{name}.{key}", f"not a studied choice; known: {sorted(STUDY_KEYS)}")
        block, k = key.split(".")
        out.setdefault(block, {})[k] = value
    return out


def train_variant(params: Mapping[str, Any], table: pd.DataFrame, train_ids: list[str], seed: int = 0):
    """Window, normalise, augment, pretrain and fit one variant: (detector, normaliser, P, context)."""
    from pipeline.models.hybrid import LstmForestDetector
    from pipeline.models.lstm import LstmForecaster

    P = int(params["window"]["P"])
    ctx = Context.from_params(params["window"].get("context"))
    w = make_windows(table, train_ids, P, ctx)
    norm = Normalizer.fit(w.X[w.y >= 0], inputs=str(params["window"]["inputs"]))
    wn = normalize_windows(w, norm)
    parts = [wn]
    aug = params.get("augment", {})
    copies, level = int(aug.get("train_copies", 0)), float(aug.get("train_level", 0.0))
    if copies and level > 0:
        rng = np.random.default_rng(int(aug.get("seed", seed)))
        sigma = channel_sigma(wn.X[wn.y >= 0])
        parts += [noisy_windows(wn, level, sigma, rng, norm, ctx) for _ in range(copies)]
    parts = [p.subset(p.y >= 0) for p in parts]
    cat = lambda k: np.concatenate([getattr(p, k) for p in parts])
    X, Xn, y, groups, has, C = cat("X"), cat("X_next"), cat("y"), cat("flight"), cat("has_next"), cat("C")
    pre = {k: v for k, v in params["pretrain"].items()}
    f = LstmForecaster(**pre).fit(X[has], Xn[has], groups=groups[has], progress=False)
    fit = {k: v for k, v in params["fit"].items()}
    fit["n_jobs"] = int(fit.get("n_jobs", 1))
    det = LstmForestDetector(f, **fit)
    n_classes = int(table["label"].max()) + 1
    det.fit(X, y, sample_weight=sample_weights(y, class_weights(y, n_classes)), context=C)
    return det, norm, P, ctx


def score_variant(det, norm: Normalizer, P: int, sets: Mapping[str, pd.DataFrame], n_classes: int,
                  alarm: Mapping[str, Any], context: Context | None = None) -> dict:
    """{set name: metrics} of one trained variant (with the flight ``context`` it was trained
    with); ``sets`` maps names to flight tables."""
    out = {}
    for name, table in sets.items():
        w = make_windows(table, sorted(table["flight_id"].astype(str).unique()), P, context)
        w = w.subset(w.y >= 0)
        proba = det.predict_proba(norm.transform(w.X), w.C)
        k = np.argmax(proba, axis=1)
        out[name] = evaluate_windows(w.y, np.asarray(det.classes_)[k], proba[np.arange(len(k)), k], w.flight, w.step,
                                     n_classes, alarm)
    return out





def real_log_scores(det, norm: Normalizer, P: int, table: pd.DataFrame, alarm: Mapping[str, Any],
                    context: Context | None = None) -> dict:
    """One trained variant on real healthy flights (every alarm is false): flights with an alarm,
    airborne minutes scored, and the longest run of windows naming one motor (with the alarm's
    probability floor) -- how close the rule (k in a row) came to firing."""
    from pipeline.metrics import alarm_startup_steps
    from hexfdi_runtime import SAMPLE_RATE_HZ, alarm_runs
    from hexfdi_runtime.alarm import alarm_settings

    alarm = alarm_settings(dict(alarm))
    k, p_min = int(alarm["k"]), float(alarm["min_probability"])
    alarms, windows, longest = 0, 0, 0
    for fid in sorted(table["flight_id"].astype(str).unique()):
        w = make_windows(table, [fid], P, context)
        if not len(w):
            continue
        proba = det.predict_proba(norm.transform(w.X), w.C)
        j = np.argmax(proba, axis=1)
        run, hit = alarm_runs(np.asarray(det.classes_)[j], proba[np.arange(len(j)), j], k, p_min,
                              int(np.searchsorted(w.step, alarm_startup_steps(alarm))), steps=w.step)
        alarms += int(hit >= 0)
        windows += len(w)
        longest = max(longest, int(run.max()))
    return {"false_alarm_flights": alarms, "airborne_minutes": windows / SAMPLE_RATE_HZ / 60.0, "longest_run": longest, "k": k}


def summarize(scores: Mapping[str, Mapping[str, dict]], in_dist: str = "in_distribution") -> dict:
    """Per variant: in-distribution (test split, and the fresh set when scored) and mean-ood
    balanced accuracy, their drop, mean right-motor rate, mean delay and mean false alarms per
    hour over the ood sets (every set but those two)."""
    rows = {}
    for variant, per_set in scores.items():
        ood = [m for s, m in per_set.items() if s not in (in_dist, FRESH)]
        mean = lambda key: (float(np.mean([m[key] for m in ood if m.get(key) is not None]))
                            if any(m.get(key) is not None for m in ood) else None)
        ind = per_set[in_dist]["balanced_accuracy"]
        rows[variant] = {"in_distribution_balanced_accuracy": ind,
                         "in_distribution_fresh_balanced_accuracy": per_set.get(FRESH, {}).get("balanced_accuracy"),
                         "ood_mean_balanced_accuracy": mean("balanced_accuracy"),
                         "drop": None if mean("balanced_accuracy") is None else ind - mean("balanced_accuracy"),
                         "ood_worst_balanced_accuracy": min(m["balanced_accuracy"] for m in ood) if ood else None,
                         "ood_mean_right_motor_rate": mean("right_motor_rate"),
                         "ood_mean_delay_steps": mean("detection_delay_steps_median"),
                         "ood_mean_false_alarms_per_hour": mean("false_alarms_per_hour"),
                         "in_distribution_false_alarms_per_hour": per_set[in_dist]["false_alarms_per_hour"]}
    return rows
