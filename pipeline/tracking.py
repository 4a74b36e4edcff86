"""MLflow tracking: one run per pipeline result, the registered detector and the champion gate.

Tracking URI: $MLFLOW_TRACKING_URI when set, else ``sqlite:///<repo root>/mlflow.db`` (absolute,
so ``dvc exp run --temp/--queue`` runs land in the same store). The ``champion`` alias moves to a
new version only when it beats the current champion on the same test windows (balanced accuracy;
the first version becomes champion).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from pipeline.metrics import balanced_accuracy, confusion_matrix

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


def ensure_experiment(name: str, root: str | os.PathLike) -> None:
    """Create the experiment if needed; with the default sqlite store its artifacts go to the
    absolute ``<repo>/mlartifacts`` (not to a path relative to a temporary working copy)."""
    import mlflow

    if mlflow.get_experiment_by_name(name) is None:
        loc = None if os.environ.get("MLFLOW_TRACKING_URI") else (store_root(root) / "mlartifacts").as_uri()
        mlflow.create_experiment(name, artifact_location=loc)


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


def champion_gate(challenger_score: float, champion_score: float | None) -> tuple[bool, str]:
    """Promote only when the challenger beats the champion on the same windows."""
    if champion_score is None:
        return True, "first registered version"
    if challenger_score > champion_score:
        return True, f"balanced accuracy {challenger_score:.4f} > champion {champion_score:.4f}"
    return False, f"balanced accuracy {challenger_score:.4f} <= champion {champion_score:.4f}"


def score_pyfunc(model, raw_windows: np.ndarray, y: np.ndarray, n_classes: int) -> float:
    pred = np.asarray(model.predict(raw_windows)).astype(int)
    return balanced_accuracy(confusion_matrix(y, pred, n_classes))


def track_run(*, root: str | os.PathLike, params: Mapping[str, Any], metrics: Mapping[str, Any],
              curves: Mapping[str, list[tuple[int, float]]], reports_dir: str | os.PathLike,
              log_detector: Callable[[], Any], raw_test: Callable[[int], tuple[np.ndarray, np.ndarray]],
              n_classes: int, experiment: str, model_name: str, alias: str = "champion",
              extra_tags: Mapping[str, str] | None = None) -> dict:
    """Log one run and gate the champion. ``log_detector()`` logs and registers the model inside
    the active run and returns its ModelInfo; ``raw_test(L)`` gives raw test windows of length L
    and their labels."""
    import mlflow
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    uri = tracking_uri(root)
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    ensure_experiment(experiment, root)
    mlflow.set_experiment(experiment)
    client = MlflowClient()
    tags = {"git_commit": git_commit(root), "dvc_lock_sha256": file_sha256(Path(root) / "dvc.lock"),
            "dvc_exp_name": os.environ.get("DVC_EXP_NAME", ""), **(extra_tags or {})}
    with mlflow.start_run() as run:
        mlflow.set_tags(tags)
        flat = {k: ("null" if v is None else str(v))[:6000] for k, v in flatten(params).items()}
        mlflow.log_params(flat)
        mlflow.log_metrics(numeric_metrics(metrics))
        for name, pts in curves.items():
            for step, value in pts:
                if value is not None and np.isfinite(value):
                    mlflow.log_metric(name, float(value), step=int(step))
        mlflow.log_artifacts(str(reports_dir), artifact_path="reports")
        info = log_detector()
        version = str(info.registered_model_version)
        new_model = mlflow.pyfunc.load_model(info.model_uri)
        try:
            champ = client.get_model_version_by_alias(model_name, alias)
        except MlflowException:
            champ = None
        L_new = new_model.unwrap_python_model().window_length
        if champ is None or str(champ.version) == version:
            X, y = raw_test(L_new)
            new_score, champ_score = score_pyfunc(new_model, X, y, n_classes), None
        else:
            champ_model = mlflow.pyfunc.load_model(f"models:/{model_name}@{alias}")
            L = max(L_new, champ_model.unwrap_python_model().window_length)
            X, y = raw_test(L)  # the same windows for both (each model uses its last L steps)
            new_score = score_pyfunc(new_model, X, y, n_classes)
            champ_score = score_pyfunc(champ_model, X, y, n_classes)
        promote, reason = champion_gate(new_score, champ_score)
        if promote:
            client.set_registered_model_alias(model_name, alias, version)
        gate_tags = {"gate.challenger_balanced_accuracy": f"{new_score:.6f}",
                     "gate.champion_balanced_accuracy": "" if champ_score is None else f"{champ_score:.6f}",
                     "gate.champion_version": "" if champ is None else str(champ.version),
                     "gate.promoted": str(promote).lower(), "gate.reason": reason, "gate.test_windows": str(len(y))}
        for k, v in gate_tags.items():
            client.set_model_version_tag(model_name, version, k, v)
        mlflow.set_tags(gate_tags)
        current = client.get_model_version_by_alias(model_name, alias)
        return {"run_id": run.info.run_id, "experiment_id": run.info.experiment_id, "experiment": experiment,
                "model_name": model_name, "model_version": version, "champion_version": str(current.version),
                "promoted": promote, "reason": reason, "challenger_balanced_accuracy": new_score,
                "champion_balanced_accuracy": champ_score, "tracking_uri": uri}
