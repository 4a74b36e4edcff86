"""MLflow tracking: the store, the experiment and one run per pipeline result with its registered
detector; the champion alias follows the gate (:mod:`pipeline.ops.gate`).

Tracking URI: $MLFLOW_TRACKING_URI when set, else ``sqlite:///<repo root>/mlflow.db`` (absolute,
so ``dvc exp run --temp/--queue`` runs land in the same store). The ``champion`` alias moves to a
new version only when the gate (:func:`pipeline.ops.gate.champion_gate`, params ``track.gate``)
passes.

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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from hexfdi_runtime.alarm import alarm_settings
from pipeline.ops.gate import (
    MODEL_SHA_TAG,
    TEST_FLIGHTS_ARTIFACT,
    GateInputs,
    GateOutcome,
    gate_tags,
    run_gate,
)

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


@dataclass(frozen=True)
class RunInputs:
    """What one MLflow run logs: into experiment ``experiment`` of the store of the repository
    ``root`` (:func:`tracking_uri`), params.yaml (flattened), ``metrics`` (nested, to their
    dotted names), ``curves`` (metric name -> (step, value) points), every report under
    ``reports_dir`` as an artifact, ``headline`` (reports/headline.json, the metrics
    ``headline.<key>``; None values left out), ``extra_tags``, and its ``name`` (None:
    :func:`run_name`)."""

    root: str | os.PathLike
    experiment: str
    params: Mapping[str, Any]
    metrics: Mapping[str, Any]
    curves: Mapping[str, list[tuple[int, float]]]
    reports_dir: str | os.PathLike
    headline: Mapping[str, Any] | None = None
    extra_tags: Mapping[str, str] | None = None
    name: str | None = None


@dataclass(frozen=True)
class ModelInputs:
    """The detector the run registers: ``log_detector()`` logs and registers it as ``model_name``
    inside the active run and returns its ModelInfo; ``alias`` is the champion's alias;
    ``model_sha256`` (:func:`artifacts_sha256` of the logged artifacts, None: not tagged) tags
    the new version, so that a champion with the same digest is known to be the same model."""

    log_detector: Callable[[], Any]
    model_name: str
    alias: str = "champion"
    model_sha256: str | None = None


def track_run(run: RunInputs, model: ModelInputs, gate: GateInputs) -> dict:
    """Log one run, register the detector and gate the champion (:func:`pipeline.ops.gate.run_gate`):
    the alias moves to the new version when the gate passes; the comparison goes to the new
    version's tags (``gate.*``) and, with the versions, to the run's tags. Returns what
    reports/mlflow.json holds."""
    import mlflow
    from mlflow.tracking import MlflowClient

    gate = replace(gate, alarm=alarm_settings(gate.alarm))
    root = run.root
    uri = tracking_uri(root)
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    ensure_experiment(run.experiment, root, headline_keys=sorted(run.headline or {}))
    mlflow.set_experiment(run.experiment)
    client = MlflowClient()
    with mlflow.start_run(run_name=run.name or run_name(root)) as active:
        mlflow.set_tags(_run_tags(root, run.extra_tags))
        _log_contents(run, gate.test_flights)
        info = model.log_detector()
        version = str(info.registered_model_version)
        if model.model_sha256:
            client.set_model_version_tag(model.model_name, version, MODEL_SHA_TAG, model.model_sha256)
        new_model = mlflow.pyfunc.load_model(info.model_uri)
        out = run_gate(client, new_model, version, gate, model_name=model.model_name, alias=model.alias,
                       model_sha256=model.model_sha256)
        if out.promoted:
            client.set_registered_model_alias(model.model_name, model.alias, version)
        tags = gate_tags(out, gate)
        for k, v in tags.items():
            client.set_model_version_tag(model.model_name, version, k, v)
        current = client.get_model_version_by_alias(model.model_name, model.alias)
        mlflow.set_tags({**tags, "champion_version": str(current.version), "model_version": version,
                         "mlflow.note.content": f"{model.model_name} v{version}; champion v{current.version}. "
                                                f"Gate: {out.reason}"[:5000]})
        return _result(active, run.experiment, model.model_name, version, str(current.version), out, uri)


def _result(active, experiment: str, model_name: str, version: str, champion_version: str, out: GateOutcome,
            uri: str) -> dict:
    """What reports/mlflow.json holds: the run, the versions, the gate's decision and scores."""
    new_scores, champ_scores = out.challenger_scores, out.champion_scores
    return {"run_id": active.info.run_id, "run_name": active.info.run_name,
            "experiment_id": active.info.experiment_id, "experiment": experiment,
            "model_name": model_name, "model_version": version, "champion_version": champion_version,
            "previous_champion_version": None if out.champion is None else str(out.champion.version),
            "promoted": out.promoted, "reason": out.reason, "challenger": new_scores, "champion": champ_scores,
            "gate_flights": len(out.flights), "gate_windows": out.n_windows, "note": out.note,
            "challenger_balanced_accuracy": new_scores["balanced_accuracy"],
            "champion_balanced_accuracy": None if champ_scores is None else champ_scores["balanced_accuracy"],
            "tracking_uri": uri, "ui_path": ui_path(active.info.experiment_id)}


def _run_tags(root, extra_tags: Mapping[str, str] | None) -> dict:
    """What ran: the commit, the lock, the DVC experiment, uncommitted changes."""
    changed = uncommitted_changes(root)
    return {"git_commit": git_commit(root), "dvc_lock_sha256": file_sha256(Path(root) / "dvc.lock"),
            "dvc_exp_name": os.environ.get("DVC_EXP_NAME", ""),
            "git_dirty": "unknown" if changed is None else str(bool(changed)).lower(),
            "git_changed": ", ".join(changed or [])[:5000], **(extra_tags or {})}


def _log_contents(run: RunInputs, test_flights) -> None:
    """Into the active run: params (flattened), the headline and numeric metrics, the curves by
    step, the reports and the test flights the gate will use next time."""
    import mlflow

    flat = {k: ("null" if v is None else str(v))[:6000] for k, v in flatten(run.params).items()}
    mlflow.log_params(flat)
    mlflow.log_metrics({**headline_metrics(run.headline or {}), **numeric_metrics(run.metrics)})
    for curve, pts in run.curves.items():
        for step, value in pts:
            if value is not None and np.isfinite(value):
                mlflow.log_metric(curve, float(value), step=int(step))
    mlflow.log_artifacts(str(run.reports_dir), artifact_path="reports")
    mlflow.log_dict(sorted(map(str, test_flights)), TEST_FLIGHTS_ARTIFACT)
