"""MLflow tracking: one run per pipeline result, the registered detector and the champion gate.

Tracking URI: $MLFLOW_TRACKING_URI when set, else ``sqlite:///<repo root>/mlflow.db`` (absolute,
so ``dvc exp run --temp/--queue`` runs land in the same store). The ``champion`` alias moves to a
new version only when the gate (:func:`champion_gate`, params ``track.gate``) passes: on the same
windows (the champion's and the challenger's test flights) the challenger's balanced accuracy is
not worse by more than a margin, its alarm-rule false alarms per flight hour are not higher, and its
runtime latency is within the budget; the first version becomes champion.

What a run looks like (:func:`track_run`): its name says what ran (:func:`run_name`: the DVC
experiment, else ``repro-<short commit>``, ``-dirty`` when the pipeline's inputs have uncommitted
changes); the headline numbers (reports/headline.json, :mod:`pipeline.reports.headline`) are the metrics
``headline.<key>``, which sort together; the detail stays under its namespaces (``eval.*`` from
reports/metrics.json, ``pretrain.*``, the curves) and every report is an artifact under
``reports/``; the tags ``champion_version``, ``model_version``, ``gate.promoted`` and
``gate.reason`` say what the gate decided. The experiment is tagged as a model-development
experiment (``mlflow.experimentKind``), carries a description of all this
(``mlflow.note.content``) and a runs-table view with the headline columns (:func:`ui_path`).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from hexfdi_runtime.alarm import alarm_settings
from pipeline.evaluation.metrics import alarm_startup_steps, balanced_accuracy, confusion_matrix

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


def store_root(root: str | os.PathLike) -> Path:
    """The repository that owns the MLflow store. ``dvc exp run --temp/--queue`` runs a stage in a
    copy under ``<repo>/.dvc/tmp/exps/...``; its runs belong to ``<repo>``, not to the copy."""
    r = Path(root).resolve()
    parts = r.parts
    for i in range(len(parts) - 3):
        if parts[i:i + 3] == (".dvc", "tmp", "exps"):
            return Path(*parts[:i])
    return r


def tracking_uri(root: str | os.PathLike) -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{store_root(root) / 'mlflow.db'}"


EXPERIMENT_KIND = "custom_model_development"
"""``mlflow.experimentKind``: the experiment is model training, not a GenAI app."""

HEADLINE_PREFIX = "headline."
"""The headline numbers' metric names: ``headline.<key>`` of reports/headline.json."""

HEADLINE_VIEW = "headline"
"""The experiment's shared runs-table view (tag ``mlflow.sharedViewState.headline``): the
headline columns, the model version and the gate's decision."""

VIEW_TAGS = ("champion_version", "gate.promoted")
"""The run tags the headline view shows after the headline metrics."""


def ui_path(experiment_id: str) -> str:
    """The MLflow UI's address (after the server's root) of the experiment's runs table with the
    headline view. ``workflowType=machine_learning``: the MLflow 3.18 UI chooses between its GenAI
    and its model-training pages from this (or from the sidebar switch the browser remembers), not
    from the ``mlflow.experimentKind`` tag; without it a new browser opens the GenAI overview."""
    return f"#/experiments/{experiment_id}/runs?viewStateShareKey={HEADLINE_VIEW}&workflowType=machine_learning"


def headline_view_state(keys) -> dict:
    """The runs-table state the UI loads from ``mlflow.sharedViewState.<key>`` (what its Share
    button stores): the headline metrics of these keys (sorted), the model version, the gate's
    decision; the metric and tag columns wide enough for their names (px)."""
    cols = ([f"metrics.`{HEADLINE_PREFIX}{k}`" for k in sorted(keys)] + ["attributes.`Models`"]
            + [f"tags.`{k}`" for k in VIEW_TAGS])
    widths = {c: max(100, round(6.5 * (len(c) - len(c.split(".`")[0]) - 3)) + 24) for c in cols
              if not c.startswith("attributes.")}
    # the UI applies a column's width only to the columns listed in columnOrder
    return {"selectedColumns": cols, "columnOrder": cols, "columnWidths": widths}


def experiment_note(experiment_id: str) -> str:
    """The experiment's description (``mlflow.note.content``, Markdown)."""
    view = f"[the headline view]({ui_path(experiment_id)})"
    return f"""hexfdi motor-fault detection, one run per `dvc repro` / `dvc exp run`: {view}.

- **Run name**: the DVC experiment's name, else `repro-<short commit>`, with `-dirty` when the
  pipeline's inputs (code, params, data; not what `dvc repro` writes) had uncommitted changes.
- **Metrics** `headline.*`: the detector's headline (reports/headline.json): `bacc_test`,
  `bacc_fresh`, `bacc_ood` (balanced accuracy on the test flights, fresh flights, mean of
  the ood sets), `right_motor` (faulty flights whose alarm names the failed motor), `fa_per_h`
  (false alarms per flight hour), `delay_ms` (median alarm delay), `real_fa` (false alarms on
  the real healthy logs), `soak_fa` / `soak_h` (false alarms in the soak's hours of healthy
  flight / those hours, reports/soak.md), `p50_us` (streaming latency),
  `npz_bytes` (detector file); the closed loop's
  `surv_hexfdi`, `surv_none`, `surv_oracle0` (survival of the hexa's complete stops with the
  runtime's alarm telling the controller, with nobody telling it, with the 0 ms oracle:
  reports/recovery.md). The detail: `eval.<model>.*`
  (reports/metrics.json, test flights), `pretrain.*`, the loss and noise curves; every report is
  under the run's artifacts `reports/`.
- **Tags**: `champion_version` (the version holding the champion alias after the run),
  `model_version` (the run's registered version), `gate.promoted` and `gate.reason` (the
  champion gate), `git_commit`, `git_dirty`, `dvc_exp_name`.
- **Params**: all of params.yaml, flattened (`fit.n_estimators`, ...)."""


def ensure_experiment(name: str, root: str | os.PathLike, headline_keys=()) -> str:
    """Create the experiment if needed, with the default sqlite store its artifacts in the
    absolute ``<repo>/mlartifacts`` (not in a path relative to a temporary working copy). Tag it,
    new or existing: ``mlflow.experimentKind`` (a model-development experiment),
    ``mlflow.note.content`` (:func:`experiment_note`) and, given the keys of the headline, its
    view (:func:`headline_view_state`). Its id."""
    import mlflow
    from mlflow.tracking import MlflowClient

    exp = mlflow.get_experiment_by_name(name)
    if exp is None:
        loc = None if os.environ.get("MLFLOW_TRACKING_URI") else (store_root(root) / "mlartifacts").as_uri()
        exp_id, tags = mlflow.create_experiment(name, artifact_location=loc), {}
    else:
        exp_id, tags = exp.experiment_id, exp.tags
    client = MlflowClient()
    want = {"mlflow.experimentKind": EXPERIMENT_KIND, "mlflow.note.content": experiment_note(exp_id),
            **({f"mlflow.sharedViewState.{HEADLINE_VIEW}": json.dumps(headline_view_state(headline_keys))}
               if headline_keys else {})}
    for key, value in want.items():
        if tags.get(key) != value:
            client.set_experiment_tag(exp_id, key, value)
    return exp_id


def _pipeline_outputs(root: Path) -> list[str]:
    """What ``dvc repro`` writes: dvc.lock, every stage's outs, metrics and plots, and the
    .gitignore beside each (where DVC lists the cached ones); repo paths."""
    import yaml

    out = ["dvc.lock"]
    try:
        stages = (yaml.safe_load((root / "dvc.yaml").read_text()) or {}).get("stages", {}) or {}
    except (OSError, yaml.YAMLError):
        return out
    for stage in stages.values():
        for kind in ("outs", "metrics", "plots"):
            for entry in (stage or {}).get(kind, []) or []:
                path = next(iter(entry), None) if isinstance(entry, dict) else entry
                if isinstance(path, str) and path:
                    path = path.rstrip("/")
                    parent = path.rpartition("/")[0]
                    out += [path, f"{parent}/.gitignore" if parent else ".gitignore"]
    return out


def uncommitted_changes(root: str | os.PathLike) -> list[str] | None:
    """Git-tracked files with uncommitted changes that are inputs of the pipeline: everything
    ``git status`` reports as changed (not untracked files) except what ``dvc repro`` itself
    writes (dvc.lock, the stages' outputs; several are git-tracked reports, so every run that
    changes a number would otherwise count as dirty). None when ``root`` is not a git checkout."""
    r = Path(root)
    try:
        proc = subprocess.run(["git", "status", "--porcelain", "-z", "--untracked-files=no"], cwd=r,
                              capture_output=True, text=True, check=True)
    except (subprocess.CalledProcessError, FileNotFoundError):
        return None
    fields = proc.stdout.split("\0")
    paths, i = [], 0
    while i < len(fields):
        f = fields[i]
        i += 1
        if len(f) < 4:
            continue
        paths.append(f[3:])
        if f[0] in "RC":       # a rename or copy: the next field is the old path
            paths.append(fields[i])
            i += 1
    outs = _pipeline_outputs(r)
    return sorted({p for p in paths if not any(p == o or p.startswith(o + "/") for o in outs)})


def run_name(root: str | os.PathLike, env: Mapping[str, str] | None = None) -> str:
    """What ran: ``DVC_EXP_NAME`` under ``dvc exp run`` (the experiment commit holds its own
    changes), else ``repro-<short commit>``, with ``-dirty`` when :func:`uncommitted_changes`
    lists anything."""
    env = os.environ if env is None else env
    if env.get("DVC_EXP_NAME"):
        return env["DVC_EXP_NAME"]
    commit = git_commit(root)
    name = f"repro-{commit[:7]}" if commit != "unknown" else "repro-unknown"
    return name + ("-dirty" if uncommitted_changes(root) else "")


def flatten(d: Mapping[str, Any], prefix: str = "", sep: str = ".") -> dict[str, Any]:
    """Nested mapping -> {"a.b.c": value}; lists of scalars are kept as one value."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{sep}{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(v, key, sep))
        else:
            out[key] = v
    return out


def headline_metrics(headline: Mapping[str, Any]) -> dict[str, float]:
    """reports/headline.json as MLflow metrics ``headline.<key>`` (the numbers only; a None, a
    NaN or a bool is left out)."""
    return {f"{HEADLINE_PREFIX}{k}": float(v) for k, v in headline.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)}


def numeric_metrics(metrics: Mapping[str, Any]) -> dict[str, float]:
    """The scalar numbers of a (nested) metrics mapping; list items get an index suffix."""
    out = {}
    for k, v in flatten(metrics).items():
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float)) and v is not None and np.isfinite(v):
            out[k] = float(v)
        elif isinstance(v, list) and v and all(isinstance(x, (int, float)) or x is None for x in v):
            for i, x in enumerate(v):
                if x is not None and np.isfinite(x):
                    out[f"{k}.{i}"] = float(x)
    return out


def git_commit(root: str | os.PathLike) -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "unknown"


def file_sha256(path: str | os.PathLike) -> str:
    p = Path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.exists() else "none"


def artifacts_sha256(artifacts: Mapping[str, str | os.PathLike]) -> str:
    """One sha256 over a model's artifacts ({name: file or folder}, as ``mlflow.pyfunc.log_model``
    takes them): each file's name, path within its artifact and bytes, in sorted order. Two models
    with the same digest load the same bytes (the pyfunc class is pickled by reference), so they
    give the same predictions."""
    h = hashlib.sha256()
    for name in sorted(artifacts):
        root = Path(artifacts[name])
        files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
        for f in files:
            h.update(f"{name}/{f.relative_to(root) if root.is_dir() else f.name}\0".encode())
            h.update(f.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


MODEL_SHA_TAG = "model_sha256"
"""The model version tag holding :func:`artifacts_sha256` of its artifacts."""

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
    except Exception:  # noqa: BLE001 -- an older run without the artifact
        return None


def track_run(*, root: str | os.PathLike, params: Mapping[str, Any], metrics: Mapping[str, Any],
              curves: Mapping[str, list[tuple[int, float]]], reports_dir: str | os.PathLike,
              log_detector: Callable[[], Any], windows_of: Callable[[int, list[str]], Any],
              test_flights: list[str], n_classes: int, experiment: str, model_name: str,
              alias: str = "champion", gate: GateConfig = GateConfig(), alarm: Mapping[str, Any] | None = None,
              latency_p50_ms: float | None = None, extra_tags: Mapping[str, str] | None = None,
              headline: Mapping[str, Any] | None = None, name: str | None = None,
              soak_windows_of: Callable[[int, Any], Any] | None = None, model_sha256: str | None = None) -> dict:
    """Log one run and gate the champion.

    ``headline`` (reports/headline.json) goes to the metrics ``headline.<key>`` (None values are
    left out), ``metrics`` (nested) to their dotted names; ``name`` is the run name (default
    :func:`run_name`).

    ``log_detector()`` logs and registers the model inside the active run and returns its
    ModelInfo; ``windows_of(L, flight_ids, context)`` gives the labelled raw windows (length L)
    of those flights from the current flight table, with the flight context a model reads
    (:class:`pipeline.prep.windowing.Context`). The gate compares challenger and champion on the same
    windows: the union of the champion's test flights (logged with its run) and the challenger's
    ``test_flights``, as far as they are in the table. ``soak_windows_of(L, context)`` (optional)
    gives the soak's healthy raw windows: both models' alarm events per hour on them enter the
    gate too (:func:`soak_scores`). The comparison goes to the new model version's tags
    (``gate.*``).

    ``model_sha256`` (:func:`artifacts_sha256` of the logged artifacts) tags the new version; a
    champion tagged with the same digest is the same model, so its scores on the same windows are
    the challenger's: they are not computed twice (the gate's reason says so)."""
    import mlflow
    from mlflow.tracking import MlflowClient

    alarm = alarm_settings(alarm)
    uri = tracking_uri(root)
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    ensure_experiment(experiment, root, headline_keys=sorted(headline or {}))
    mlflow.set_experiment(experiment)
    client = MlflowClient()
    with mlflow.start_run(run_name=name or run_name(root)) as run:
        mlflow.set_tags(_run_tags(root, extra_tags))
        _log_contents(params, metrics, headline, curves, reports_dir, test_flights)
        info = log_detector()
        version = str(info.registered_model_version)
        if model_sha256:
            client.set_model_version_tag(model_name, version, MODEL_SHA_TAG, model_sha256)
        new_model = mlflow.pyfunc.load_model(info.model_uri)
        champ, champ_model, L, flights, note = _gate_flights(client, new_model, version, model_name, alias, test_flights,
                                                             model_sha256)
        # the same windows for both (each model uses its last L steps and its own flight context)
        W = windows_of(L, flights, new_model.unwrap_python_model().context)
        new_scores, champ_scores, promote, reason = _gate(new_model, champ, champ_model, W, L, flights, windows_of,
                                                          soak_windows_of, n_classes, alarm, gate, latency_p50_ms)
        if champ is not None and champ_model is None:
            reason += f" (the champion v{champ.version} is this model: artifacts sha256 {model_sha256[:12]})"
        if promote:
            client.set_registered_model_alias(model_name, alias, version)
        gate_tags = _gate_tags(new_scores, champ_scores, champ, gate, latency_p50_ms, promote, reason, flights, W, note)
        for k, v in gate_tags.items():
            client.set_model_version_tag(model_name, version, k, v)
        current = client.get_model_version_by_alias(model_name, alias)
        mlflow.set_tags({**gate_tags, "champion_version": str(current.version), "model_version": version,
                         "mlflow.note.content": f"{model_name} v{version}; champion v{current.version}. "
                                                f"Gate: {reason}"[:5000]})
        return {"run_id": run.info.run_id, "run_name": run.info.run_name, "experiment_id": run.info.experiment_id,
                "experiment": experiment,
                "model_name": model_name, "model_version": version, "champion_version": str(current.version),
                "previous_champion_version": None if champ is None else str(champ.version),
                "promoted": promote, "reason": reason, "challenger": new_scores, "champion": champ_scores,
                "gate_flights": len(flights), "gate_windows": int(len(W.y)), "note": note,
                "challenger_balanced_accuracy": new_scores["balanced_accuracy"],
                "champion_balanced_accuracy": None if champ_scores is None else champ_scores["balanced_accuracy"],
                "tracking_uri": uri, "ui_path": ui_path(run.info.experiment_id)}


def _run_tags(root, extra_tags: Mapping[str, str] | None) -> dict:
    """What ran: the commit, the lock, the DVC experiment, uncommitted changes."""
    changed = uncommitted_changes(root)
    return {"git_commit": git_commit(root), "dvc_lock_sha256": file_sha256(Path(root) / "dvc.lock"),
            "dvc_exp_name": os.environ.get("DVC_EXP_NAME", ""),
            "git_dirty": "unknown" if changed is None else str(bool(changed)).lower(),
            "git_changed": ", ".join(changed or [])[:5000], **(extra_tags or {})}


def _log_contents(params, metrics, headline, curves, reports_dir, test_flights) -> None:
    """Into the active run: params (flattened), the headline and numeric metrics, the curves by
    step, the reports and the test flights the gate will use next time."""
    import mlflow

    flat = {k: ("null" if v is None else str(v))[:6000] for k, v in flatten(params).items()}
    mlflow.log_params(flat)
    mlflow.log_metrics({**headline_metrics(headline or {}), **numeric_metrics(metrics)})
    for curve, pts in curves.items():
        for step, value in pts:
            if value is not None and np.isfinite(value):
                mlflow.log_metric(curve, float(value), step=int(step))
    mlflow.log_artifacts(str(reports_dir), artifact_path="reports")
    mlflow.log_dict(sorted(map(str, test_flights)), TEST_FLIGHTS_ARTIFACT)


def _gate_flights(client, new_model, version: str, model_name: str, alias: str, test_flights,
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


def _gate(new_model, champ, champ_model, W, L, flights, windows_of, soak_windows_of, n_classes, alarm, gate,
          latency_p50_ms):
    """Both models' scores on the same windows (and soak windows), and the gate's decision. A
    champion without its model (``champ_model`` None) is the challenger's own model: its scores
    are the challenger's."""
    new_scores = gate_scores(new_model, W, n_classes, alarm)
    new_scores["latency_p50_ms"] = latency_p50_ms
    if soak_windows_of is not None:
        new_scores.update(soak_scores(new_model, soak_windows_of(L, new_model.unwrap_python_model().context), alarm))
    if champ is not None and champ_model is None:
        same = {k: v for k, v in new_scores.items() if k != "latency_p50_ms"}
        promote, reason = champion_gate(new_scores, same, gate)
        return new_scores, same, promote, reason
    new_classes = list(new_model.unwrap_python_model().detector.classes_)
    champ_classes = None if champ_model is None else list(champ_model.unwrap_python_model().detector.classes_)
    if champ_model is not None and champ_classes != new_classes:
        # another airframe (motor count): the two cannot be scored on the same windows
        return new_scores, None, False, (f"not promoted: the champion v{champ.version} classifies {champ_classes}, "
                                         f"this model {new_classes} (another airframe); register it under its own "
                                         f"track.model_name")
    champ_scores = None if champ_model is None else gate_scores(
        champ_model, windows_of(L, flights, champ_model.unwrap_python_model().context), n_classes, alarm)
    if champ_scores is not None and soak_windows_of is not None:
        champ_scores.update(soak_scores(champ_model, soak_windows_of(L, champ_model.unwrap_python_model().context),
                                        alarm))
    promote, reason = champion_gate(new_scores, champ_scores, gate)
    return new_scores, champ_scores, promote, reason


def _gate_tags(new_scores, champ_scores, champ, gate, latency_p50_ms, promote, reason, flights, W, note) -> dict:
    """The gate's comparison as the new model version's tags (``gate.*``)."""
    def fmt(x):
        return "" if x is None else (f"{x:.6f}" if isinstance(x, float) else str(x))
    champ_get = lambda key: None if champ_scores is None else champ_scores.get(key)
    return {"gate.challenger_balanced_accuracy": fmt(new_scores["balanced_accuracy"]),
            "gate.challenger_false_alarms_per_hour": fmt(new_scores["false_alarms_per_hour"]),
            "gate.challenger_latency_p50_ms": fmt(latency_p50_ms),
            "gate.champion_balanced_accuracy": fmt(champ_get("balanced_accuracy")),
            "gate.champion_false_alarms_per_hour": fmt(champ_get("false_alarms_per_hour")),
            "gate.challenger_soak_false_alarms_per_hour": fmt(new_scores.get("soak_false_alarms_per_hour")),
            "gate.champion_soak_false_alarms_per_hour": fmt(champ_get("soak_false_alarms_per_hour")),
            "gate.champion_version": "" if champ is None else str(champ.version),
            "gate.margin": f"{gate.balanced_accuracy_margin:g}",
            "gate.latency_budget_ms": fmt(gate.latency_budget_ms),
            "gate.promoted": str(promote).lower(), "gate.reason": reason[:5000],
            "gate.test_flights": str(len(flights)), "gate.test_windows": str(len(W.y)),
            "gate.note": note}
