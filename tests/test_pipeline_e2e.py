"""End to end: the real `dvc repro` on tiny params in a temporary git repo, tracked in MLflow.

One test walks the user's day: first repro (with a bad flight dropped into the raw data), a
second repro that does nothing, a forest change that reruns fit and later stages only.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

TINY = {
    "simulate": {"flights_per_motor": 2, "healthy_flights": 3,
                 "mission": {"onset_s": [1.0, 2.0], "post_fault_s": 1.5, "altitude_m": [2.0, 3.0]}},
    "pretrain": {"hidden_size": 8, "max_epochs": 1, "batch_size": 64, "threads": 1},
    "fit": {"n_estimators": 5, "n_jobs": 1},
    "baselines": [
        {"name": "logistic_regression", "max_iter": 200},
        {"name": "svm", "max_train_samples": 300},
        {"name": "random_forest", "n_estimators": 5, "n_jobs": 1},
        {"name": "rotation_forest", "n_estimators": 3, "max_features": "sqrt", "max_train_samples": 500, "n_jobs": 1},
        {"name": "mlp", "epochs": 1, "threads": 1},
        {"name": "lstm_classifier", "epochs": 1, "threads": 1},
        {"name": "rate_residual"},
    ],
}


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _run(cmd: list[str], cwd: Path, env: dict) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{out[-6000:]}"
    return out


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """A copy of the project's tracked files in a fresh git repo, with tiny params."""
    dst = tmp_path_factory.mktemp("e2e") / "hexfdi"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file() and not f.startswith("tests/"):
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    params = yaml.safe_load((dst / "params.yaml").read_text())
    (dst / "params.yaml").write_text(yaml.safe_dump(_merge(params, TINY), sort_keys=False))
    git = lambda *a: subprocess.run(["git", *a], cwd=dst, check=True, capture_output=True)
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "tiny copy")
    return dst


@pytest.fixture(scope="module")
def env(project) -> dict:
    e = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_TRACKING", "DVC_"))}
    e.update(PATH=f"{BIN}{os.pathsep}{e.get('PATH', '')}", DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true",
             PYTHONPATH=str(project))
    return e


def _nan_flight(project: Path) -> None:
    """A flight CSV with NaNs in the user's raw folder, with its labels row."""
    t = np.arange(200) / 50.0
    df = pd.DataFrame({"t": t, **{c: np.zeros(200) for c in ["roll_rate", "pitch_rate", "yaw_rate", "roll_rate_sp",
                                                            "pitch_rate_sp", "yaw_rate_sp"]}})
    df.loc[50:60, "pitch_rate"] = np.nan
    df.to_csv(project / "data/raw/real/bad_nan.csv", index=False)
    with open(project / "data/raw/real/labels.csv", "a") as f:
        f.write("bad_nan.csv,0,,\n")


@pytest.mark.slow
def test_dvc_repro_end_to_end(project, env):
    _nan_flight(project)
    out1 = _run(["dvc", "repro"], project, env)
    for stage in ("simulate", "ingest", "validate", "window", "weights", "augment", "pretrain", "fit", "baselines",
                  "evaluate", "report", "track"):
        assert f"Running stage '{stage}'" in out1, stage

    # The NaN flight is quarantined with its reason; the rest went on.
    report = json.loads((project / "reports/validation.json").read_text())
    bad = report["flights"]["bad_nan"]
    assert bad["passed"] is False
    assert any("null" in f["expectation"].lower() for f in bad["failures"]), bad["failures"]
    assert report["n_valid"] == 3 + 2 * 6

    metrics = json.loads((project / "reports/metrics.json").read_text())["lstm_rf"]
    for key in ("balanced_accuracy", "precision", "recall", "f1", "per_class_accuracy", "confusion_matrix",
                "detection_delay_steps_median", "false_alarms_per_hour"):
        assert key in metrics, key
    assert len(metrics["per_class_accuracy"]) == 7
    assert 0.0 <= metrics["balanced_accuracy"] <= 1.0
    noise = json.loads((project / "reports/noise.json").read_text())["lstm_rf"]
    assert [p["level"] for p in noise] == pytest.approx([0.2 * i for i in range(10)])
    assert (project / "reports/figures/confusion_lstm_rf.png").stat().st_size > 1000

    # Second repro: nothing to do.
    out2 = _run(["dvc", "repro"], project, env)
    assert "Running stage" not in out2, out2

    # The MLflow store of the repo: one run with params, metrics, artifacts; champion alias.
    import mlflow
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{project / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    exp = client.get_experiment_by_name("hexfdi")
    runs = client.search_runs([exp.experiment_id])
    assert len(runs) == 1
    run = runs[0]
    assert run.data.params["fit.n_estimators"] == "5" and run.data.params["window.P"] == "3"
    assert run.data.metrics["eval.lstm_rf.balanced_accuracy"] == pytest.approx(metrics["balanced_accuracy"])
    assert len(client.get_metric_history(run.info.run_id, "pretrain.train_loss")) == 1
    assert run.data.tags["git_commit"] != "unknown"
    arts = {a.path for a in client.list_artifacts(run.info.run_id, "reports")}
    assert "reports/metrics.json" in arts
    champ = client.get_model_version_by_alias("hexfdi-detector", "champion")
    assert str(champ.version) == "1" and champ.run_id == run.info.run_id
    tracked = json.loads((project / "reports/mlflow.json").read_text())
    assert tracked["run_id"] == run.info.run_id and tracked["promoted"] is True

    # A forest change reruns fit and later stages, not pretrain.
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["fit"]["n_estimators"] = 6
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    out3 = _run(["dvc", "repro"], project, env)
    assert "Running stage 'fit'" in out3 and "Running stage 'evaluate'" in out3 and "Running stage 'track'" in out3
    for stage in ("simulate", "ingest", "validate", "window", "pretrain"):
        assert f"Running stage '{stage}'" not in out3, stage
    assert len(client.search_runs([exp.experiment_id])) == 2
    v2 = client.get_model_version("hexfdi-detector", "2")
    assert v2.tags["gate.champion_version"] == "1"
    promoted = v2.tags["gate.promoted"] == "true"
    now = str(client.get_model_version_by_alias("hexfdi-detector", "champion").version)
    assert now == ("2" if promoted else "1")
