"""The champion gate: whether a newly registered detector (the challenger) replaces the champion.

On the same windows (the champion's and the challenger's test flights) the challenger's balanced
accuracy must not be worse by more than a margin, its alarm-rule false alarms per flight hour not
higher (nor its alarm events per hour on the soak's healthy flights), and its runtime latency
within the budget (params ``track.gate``, :class:`GateConfig`); the first version becomes
champion. :func:`run_gate` finds the champion in the registry, scores both models and decides;
:func:`gate_tags` is the comparison as the new version's ``gate.*`` tags.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hexfdi_runtime.alarm import alarm_settings
from pipeline.evaluation.metrics import alarm_startup_steps, balanced_accuracy, confusion_matrix

MODEL_SHA_TAG = "model_sha256"
"""The model version tag holding :func:`pipeline.ops.tracking.artifacts_sha256` of its artifacts."""

GATE_KEYS = ["balanced_accuracy_margin", "no_more_false_alarms", "latency_budget_ms", "no_more_soak_false_alarms"]


@dataclass(frozen=True)
class GateConfig:
    """When a challenger replaces the champion (params ``track.gate``).

    balanced_accuracy_margin: the challenger may be worse than the champion by at most this much
    (balanced accuracy, on the same windows); false alarms per flight hour (the alarm rule, same
    flights) must not be higher when ``no_more_false_alarms``, nor its alarm events per hour on
    the soak's healthy flights (both models on the same flights, data/soak) when
    ``no_more_soak_false_alarms``; the challenger's runtime streaming latency p50
    (reports/latency.json, ms) must be <= ``latency_budget_ms`` (null: no budget)."""

    balanced_accuracy_margin: float = 0.0
    no_more_false_alarms: bool = True
    latency_budget_ms: float | None = None
    no_more_soak_false_alarms: bool = True

    @classmethod
    def from_params(cls, p: Mapping[str, Any] | None) -> "GateConfig":
        from pipeline.common.params import ParamError, check_keys

        p = check_keys(dict(p or {}), GATE_KEYS, "track.gate")
        m = p.get("balanced_accuracy_margin", 0.0)
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.0 <= m < 1.0:
            raise ParamError("track.gate.balanced_accuracy_margin", f"must be a number in [0, 1), got {m!r}")
        fa = p.get("no_more_false_alarms", True)
        if not isinstance(fa, bool):
            raise ParamError("track.gate.no_more_false_alarms", f"must be true or false, got {fa!r}")
        soak = p.get("no_more_soak_false_alarms", True)
        if not isinstance(soak, bool):
            raise ParamError("track.gate.no_more_soak_false_alarms", f"must be true or false, got {soak!r}")
        lat = p.get("latency_budget_ms")
        if lat is not None and (isinstance(lat, bool) or not isinstance(lat, (int, float)) or lat <= 0):
            raise ParamError("track.gate.latency_budget_ms", f"must be a positive number (ms) or null, got {lat!r}")
        return cls(float(m), fa, None if lat is None else float(lat), soak)


def champion_gate(challenger: Mapping[str, Any], champion: Mapping[str, Any] | None,
                  cfg: GateConfig = GateConfig()) -> tuple[bool, str]:
    """Promote the challenger? Both dicts hold ``balanced_accuracy`` and ``false_alarms_per_hour``
    measured on the same windows, and ``soak_false_alarms_per_hour`` on the same soak flights
    (None: no soak); the challenger also ``latency_p50_ms`` (None when unknown). Returns
    (promote, reason) with every check in the reason."""
    checks: list[tuple[bool, str]] = []
    lat = challenger.get("latency_p50_ms")
    if cfg.latency_budget_ms is not None:
        if lat is None:
            checks.append((False, f"latency unknown (budget {cfg.latency_budget_ms:g} ms)"))
        else:
            ok = lat <= cfg.latency_budget_ms
            checks.append((ok, f"latency p50 {lat:.4f} ms {'<=' if ok else '>'} budget {cfg.latency_budget_ms:g} ms"))
    if champion is None:
        checks.insert(0, (True, "first registered version"))
    else:
        new, old = challenger["balanced_accuracy"], champion["balanced_accuracy"]
        ok = new >= old - cfg.balanced_accuracy_margin - 1e-12
        checks.append((ok, f"balanced accuracy {new:.4f} vs champion {old:.4f} "
                           f"({'within' if ok else 'worse than'} margin {cfg.balanced_accuracy_margin:g})"))
        if cfg.no_more_false_alarms:
            fn, fo = challenger.get("false_alarms_per_hour"), champion.get("false_alarms_per_hour")
            if fn is None or fo is None:
                checks.append((True, "false alarms per hour not comparable (no healthy time)"))
            else:
                ok = fn <= fo + 1e-12
                checks.append((ok, f"false alarms {fn:.3g}/h {'<=' if ok else '>'} champion {fo:.3g}/h"))
        if cfg.no_more_soak_false_alarms:
            sn, so = challenger.get("soak_false_alarms_per_hour"), champion.get("soak_false_alarms_per_hour")
            if sn is not None and so is not None:
                ok = sn <= so + 1e-12
                checks.append((ok, f"soak false alarms {sn:.3g}/h {'<=' if ok else '>'} champion {so:.3g}/h"))
    promote = all(ok for ok, _ in checks)
    failed = [msg for ok, msg in checks if not ok]
    reason = "; ".join(msg for _, msg in checks) if promote else "not promoted: " + "; ".join(failed)
    return promote, reason


def gate_scores(model, windows, n_classes: int, alarm: Mapping[str, Any]) -> dict:
    """Balanced accuracy and alarm-rule false alarms of an MLflow pyfunc detector on labelled raw
    windows (``windows``: X (n, L, 6) rad/s, y, flight, step as :class:`pipeline.prep.windowing.Windows`)."""
    from pipeline.evaluation.metrics import alarm_rule_metrics

    inner = model.unwrap_python_model()
    proba = np.asarray(inner.predict_proba({"windows": windows.X, "context": windows.C}))
    classes = np.asarray(inner.detector.classes_)
    k = np.argmax(proba, axis=1)
    pred = classes[k].astype(int)
    ba = balanced_accuracy(confusion_matrix(np.asarray(windows.y, int), pred, n_classes))
    alarm = alarm_settings(dict(alarm))
    rule = alarm_rule_metrics(windows.y, pred, proba[np.arange(len(k)), k], windows.flight, windows.step,
                              k=int(alarm["k"]), min_probability=float(alarm["min_probability"]),
                              startup_steps=alarm_startup_steps(alarm))
    return {"balanced_accuracy": ba, "false_alarms_per_hour": rule["false_alarms_per_hour"],
            "false_alarm_flights": rule["false_alarm_flights"], "healthy_hours": rule["healthy_hours"],
            "correct_flights": rule["correct_flights"], "faulty_flights": rule["faulty_flights"]}


def soak_scores(model, windows, alarm: Mapping[str, Any]) -> dict:
    """Alarm events per hour of an MLflow pyfunc detector on the soak's healthy raw windows
    (``windows`` as :class:`pipeline.prep.windowing.Windows`; every event is false,
    :func:`pipeline.soak.scoring.alarm_events`)."""
    from pipeline.evaluation.metrics import SAMPLE_RATE_HZ
    from pipeline.soak.scoring import flight_events

    inner = model.unwrap_python_model()
    if len(windows.X) == 0:
        return {"soak_false_alarms": None, "soak_hours": 0.0, "soak_false_alarms_per_hour": None}
    proba = np.asarray(inner.predict_proba({"windows": windows.X, "context": windows.C}))
    k = np.argmax(proba, axis=1)
    pred, prob = np.asarray(inner.detector.classes_)[k].astype(int), proba[np.arange(len(k)), k]
    alarm = alarm_settings(dict(alarm))
    events = sum(len(ev) for _, _, ev, _ in flight_events(pred, prob, windows.flight, windows.step,
                                                          int(alarm["k"]), float(alarm["min_probability"]),
                                                          alarm_startup_steps(alarm)))
    hours = len(pred) / SAMPLE_RATE_HZ / 3600.0
    return {"soak_false_alarms": int(events), "soak_hours": hours, "soak_false_alarms_per_hour": events / hours}


TEST_FLIGHTS_ARTIFACT = "gate/test_flights.json"


def champion_test_flights(client, run_id: str) -> list[str] | None:
    """The test flight ids logged with a champion's run (None if the run has none)."""
    import tempfile

    try:
        with tempfile.TemporaryDirectory() as tmp:
            local = client.download_artifacts(run_id, TEST_FLIGHTS_ARTIFACT, tmp)
            return [str(f) for f in json.loads(Path(local).read_text())]
    except Exception:  # noqa: BLE001 -- a run logged without the artifact
        return None



@dataclass(frozen=True)
class GateInputs:
    """What the gate scores the challenger and the champion on, and by which rule.

    ``windows_of(L, flight_ids, context)`` gives the labelled raw windows (length L) of those
    flights from the current flight table, with the flight context a model reads
    (:class:`pipeline.prep.windowing.Context`); ``test_flights`` are the challenger's test
    flights (logged with its run for the next gate); ``soak_windows_of(L, context)`` (optional)
    gives the soak's healthy raw windows (:func:`soak_scores`); ``alarm`` the alarm rule's
    settings (params ``alarm``); ``latency_p50_ms`` the challenger's runtime streaming p50 (ms,
    None: unknown)."""

    windows_of: Callable[..., Any]
    test_flights: Sequence[str]
    n_classes: int
    config: GateConfig = GateConfig()
    alarm: Mapping[str, Any] | None = None
    latency_p50_ms: float | None = None
    soak_windows_of: Callable[..., Any] | None = None


@dataclass(frozen=True)
class GateOutcome:
    """What the gate found: the champion's registered version (None: there was none), both
    models' scores (the champion's None when they could not be compared), the decision with its
    reason, the flights and the number of windows both were scored on, and a note."""

    champion: Any
    challenger_scores: dict
    champion_scores: dict | None
    promoted: bool
    reason: str
    flights: list[str]
    n_windows: int
    note: str


def run_gate(client, challenger, version: str, inputs: GateInputs, *, model_name: str, alias: str,
             model_sha256: str | None) -> GateOutcome:
    """Gate the challenger (the loaded pyfunc of ``model_name`` v``version``) against the model
    holding ``alias``. Both are scored on the same windows: the union of the champion's test
    flights (logged with its run) and the challenger's, as far as they are in the table, each
    model using its last L steps and its own flight context. A champion tagged
    :data:`MODEL_SHA_TAG` ``model_sha256`` is the challenger's own model: its scores are the
    challenger's, not computed twice (the reason says so). ``inputs.alarm`` is used as given
    (settings already checked by :func:`hexfdi_runtime.alarm.alarm_settings`)."""
    champ, champ_model, L, flights, note = _select_champion(client, challenger, version, model_name, alias,
                                                            inputs.test_flights, model_sha256)
    W = inputs.windows_of(L, flights, challenger.unwrap_python_model().context)
    new_scores, champ_scores, promote, reason = _compare(challenger, champ, champ_model, W, L, flights, inputs)
    if champ is not None and champ_model is None:
        reason += f" (the champion v{champ.version} is this model: artifacts sha256 {model_sha256[:12]})"
    return GateOutcome(champ, new_scores, champ_scores, promote, reason, flights, int(len(W.y)), note)


def _select_champion(client, new_model, version: str, model_name: str, alias: str, test_flights,
                     model_sha256: str | None = None):
    """The champion (None when there is none or it is this version), its model (None, not loaded,
    when its :data:`MODEL_SHA_TAG` is ``model_sha256``: the challenger's own), the window length
    both can be scored at, and the gate's flights: the challenger's test flights and the
    champion's (a note when the champion's run has no list)."""
    import mlflow
    from mlflow.exceptions import MlflowException

    try:
        champ = client.get_model_version_by_alias(model_name, alias)
    except MlflowException:
        champ = None
    L = new_model.unwrap_python_model().window_length
    flights, note = sorted(set(map(str, test_flights))), ""
    if champ is None or str(champ.version) == version:
        return None, None, L, flights, note
    same = bool(model_sha256) and champ.tags.get(MODEL_SHA_TAG) == model_sha256
    champ_model = None if same else mlflow.pyfunc.load_model(f"models:/{model_name}@{alias}")
    if champ_model is not None:
        L = max(L, champ_model.unwrap_python_model().window_length)
    old = champion_test_flights(client, champ.run_id)
    if old is None:
        note = "champion run has no test flight list: challenger's test flights only"
    else:
        flights = sorted(set(flights) | set(old))
    return champ, champ_model, L, flights, note


def _compare(new_model, champ, champ_model, W, L: int, flights: list[str], inputs: GateInputs):
    """Both models' scores on the same windows ``W`` (and soak windows), and the gate's decision.
    A champion without its model (``champ_model`` None) is the challenger's own model: its scores
    are the challenger's."""
    alarm, soak_windows_of = inputs.alarm, inputs.soak_windows_of
    new_scores = gate_scores(new_model, W, inputs.n_classes, alarm)
    new_scores["latency_p50_ms"] = inputs.latency_p50_ms
    if soak_windows_of is not None:
        new_scores.update(soak_scores(new_model, soak_windows_of(L, new_model.unwrap_python_model().context), alarm))
    if champ is not None and champ_model is None:
        same = {k: v for k, v in new_scores.items() if k != "latency_p50_ms"}
        promote, reason = champion_gate(new_scores, same, inputs.config)
        return new_scores, same, promote, reason
    new_classes = list(new_model.unwrap_python_model().detector.classes_)
    champ_classes = None if champ_model is None else list(champ_model.unwrap_python_model().detector.classes_)
    if champ_model is not None and champ_classes != new_classes:
        # another airframe (motor count): the two cannot be scored on the same windows
        return new_scores, None, False, (f"not promoted: the champion v{champ.version} classifies {champ_classes}, "
                                         f"this model {new_classes} (another airframe); register it under its own "
                                         f"track.model_name")
    champ_scores = None if champ_model is None else gate_scores(
        champ_model, inputs.windows_of(L, flights, champ_model.unwrap_python_model().context), inputs.n_classes,
        alarm)
    if champ_scores is not None and soak_windows_of is not None:
        champ_scores.update(soak_scores(champ_model, soak_windows_of(L, champ_model.unwrap_python_model().context),
                                        alarm))
    promote, reason = champion_gate(new_scores, champ_scores, inputs.config)
    return new_scores, champ_scores, promote, reason


def gate_tags(outcome: GateOutcome, inputs: GateInputs) -> dict:
    """The gate's comparison as the new model version's tags (``gate.*``)."""
    def fmt(x):
        return "" if x is None else (f"{x:.6f}" if isinstance(x, float) else str(x))
    new_scores, champ_scores, cfg = outcome.challenger_scores, outcome.champion_scores, inputs.config
    champ_get = lambda key: None if champ_scores is None else champ_scores.get(key)
    return {"gate.challenger_balanced_accuracy": fmt(new_scores["balanced_accuracy"]),
            "gate.challenger_false_alarms_per_hour": fmt(new_scores["false_alarms_per_hour"]),
            "gate.challenger_latency_p50_ms": fmt(inputs.latency_p50_ms),
            "gate.champion_balanced_accuracy": fmt(champ_get("balanced_accuracy")),
            "gate.champion_false_alarms_per_hour": fmt(champ_get("false_alarms_per_hour")),
            "gate.challenger_soak_false_alarms_per_hour": fmt(new_scores.get("soak_false_alarms_per_hour")),
            "gate.champion_soak_false_alarms_per_hour": fmt(champ_get("soak_false_alarms_per_hour")),
            "gate.champion_version": "" if outcome.champion is None else str(outcome.champion.version),
            "gate.margin": f"{cfg.balanced_accuracy_margin:g}",
            "gate.latency_budget_ms": fmt(cfg.latency_budget_ms),
            "gate.promoted": str(outcome.promoted).lower(), "gate.reason": outcome.reason[:5000],
            "gate.test_flights": str(len(outcome.flights)), "gate.test_windows": str(outcome.n_windows),
            "gate.note": outcome.note}
