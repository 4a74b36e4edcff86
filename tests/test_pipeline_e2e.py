"""End to end: the real `dvc repro` on tiny params in a temporary git repo, tracked in MLflow.

One test walks the user's day: first repro (with a bad flight dropped into the raw data), a
second repro that does nothing, a forest change that reruns fit and later stages only.
"""

from __future__ import annotations

import json

import pytest
import yaml


@pytest.mark.slow
def test_dvc_repro_end_to_end(pipeline_repo):
    # The first repro (with a bad flight in the raw data) is the shared fixture's (conftest.py).
    project = pipeline_repo.path
    out1 = pipeline_repo.first_repro
    for stage in ("simulate", "ingest", "validate", "window", "weights", "augment", "pretrain", "fit", "baselines",
                  "evaluate", "export", "profile", "simulate_tests", "generalize", "simulate_soak", "soak", "report",
                  "track"):
        assert f"Running stage '{stage}'" in out1, stage

    # The NaN flight is quarantined with its reason; the rest went on.
    report = json.loads((project / "reports/validation.json").read_text())
    bad = report["flights"]["bad_nan"]
    assert bad["passed"] is False
    assert any("null" in f["expectation"].lower() for f in bad["failures"]), bad["failures"]
    assert report["n_valid"] == 3 + 2 * 6

    metrics = json.loads((project / "reports/metrics.json").read_text())["lstm_rf"]
    for key in ("balanced_accuracy", "precision", "recall", "f1", "per_class_accuracy", "confusion_matrix",
                "detection_delay_steps_median", "misclassified_healthy_runs_per_hour"):
        assert key in metrics, key
    assert len(metrics["per_class_accuracy"]) == 7
    # the per-window verdict's runs are not named false alarms; the alarm rule's are
    assert "false_alarms_per_hour" not in metrics and "false_alarms_per_hour" in metrics["alarm_rule"]
    assert 0.0 <= metrics["balanced_accuracy"] <= 1.0
    # The detector reads the flight context of params (window.context) in the exported file too.
    from hexfdi_runtime import Detector

    ctx = yaml.safe_load((project / "params.yaml").read_text())["window"]["context"]
    det = Detector.load(project / "models/detector.npz")
    assert det.n_context == 3 * (len(ctx["error_tau_s"]) + len(ctx["noise_tau_s"])) > 0
    assert json.loads((project / "reports/fit.json").read_text())["n_context"] == det.n_context
    noise = json.loads((project / "reports/noise.json").read_text())["lstm_rf"]
    assert [p["level"] for p in noise] == pytest.approx([0.2 * i for i in range(10)])
    assert (project / "reports/figures/confusion_lstm_rf.png").stat().st_size > 1000
    # The ood sets: each model on each shifted set; the real quad logs are refused by the hexa detector.
    gen = json.loads((project / "reports/generalization.json").read_text())
    assert set(gen["ood"]) >= {"heavy", "slow_motors", "noisy_gyro"}
    for name, s in gen["ood"].items():
        assert s["changed"] and "balanced_accuracy" in s["models"]["lstm_rf"], name
    assert gen["lstm_rf_drop"] is not None and gen["lstm_rf_drop_fresh"] is not None
    assert gen["in_distribution_fresh_flights"] == 7 and "balanced_accuracy" in gen["in_distribution_fresh"]["lstm_rf"]
    assert "in_distribution_fresh" in (project / "reports/generalization.md").read_text()
    assert gen["real_logs"]["refused"] and "4 motors" in gen["real_logs"]["refused"][0]["reason"]

    # The soak: the detector and every baseline on healthy flight, the simulated hours among the conditions.
    soak = json.loads((project / "reports/soak.json").read_text())
    sim = soak["models"]["lstm_rf"]["conditions"]["simulated"]
    assert sim["flights"] == 2 and 0.005 < sim["hours"] < 0.02 and sim["false_alarms_per_hour_upper"] > 0
    assert {"in_distribution_fresh", "heavy", "slow_motors", "noisy_gyro", "real_logs"} <= set(soak["conditions"])
    assert soak["conditions"]["real_logs"]["flights"] == 1     # the Typhoon H480 log; the quadrotor logs are refused
    assert set(soak["models"]) == set(json.loads((project / "reports/metrics.json").read_text()))
    assert "| lstm_rf |" in (project / "reports/soak.md").read_text()
    assert (project / "reports/soak_worst.png").stat().st_size > 1000
    head = json.loads((project / "reports/headline.json").read_text())
    assert head["soak_h"] == pytest.approx(soak["models"]["lstm_rf"]["all"]["hours"], abs=0.01)

    # Second repro: nothing to do.
    out2 = pipeline_repo.run("dvc", "repro")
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
    # the headline (DVC's metrics file) under headline.*; the run named after the commit, -dirty
    # because the NaN flight's labels row is an uncommitted change of a git-tracked input
    headline = json.loads((project / "reports/headline.json").read_text())
    assert run.data.metrics["headline.bacc_test"] == pytest.approx(metrics["balanced_accuracy"], abs=5e-5)
    assert {k: run.data.metrics[f"headline.{k}"] for k, v in headline.items() if v is not None} == \
        pytest.approx({k: v for k, v in headline.items() if v is not None})
    assert run.info.run_name == f"repro-{run.data.tags['git_commit'][:7]}-dirty"
    assert run.data.tags["git_changed"] == "data/raw/real/labels.csv"
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development" and exp.tags["mlflow.note.content"]
    assert (run.data.tags["champion_version"], run.data.tags["gate.promoted"]) == ("1", "true")
    assert run.data.tags["gate.reason"].startswith("first registered version")
    arts = {a.path for a in client.list_artifacts(run.info.run_id, "reports")}
    assert {"reports/metrics.json", "reports/headline.json", "reports/generalization.json"} <= arts
    champ = client.get_model_version_by_alias("hexfdi-detector", "champion")
    assert str(champ.version) == "1" and champ.run_id == run.info.run_id
    tracked = json.loads((project / "reports/mlflow.json").read_text())
    assert tracked["run_id"] == run.info.run_id and tracked["promoted"] is True

    # A forest change reruns fit and later stages, not pretrain.
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["fit"]["n_estimators"] = 6
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    out3 = pipeline_repo.run("dvc", "repro")
    assert "Running stage 'fit'" in out3 and "Running stage 'evaluate'" in out3 and "Running stage 'track'" in out3
    for stage in ("simulate", "ingest", "validate", "window", "pretrain", "simulate_tests"):
        assert f"Running stage '{stage}'" not in out3, stage
    assert "Running stage 'generalize'" in out3        # scored again, on the test sets simulated once
    assert len(client.search_runs([exp.experiment_id])) == 2
    v2 = client.get_model_version("hexfdi-detector", "2")
    assert v2.tags["gate.champion_version"] == "1"
    promoted = v2.tags["gate.promoted"] == "true"
    now = str(client.get_model_version_by_alias("hexfdi-detector", "champion").version)
    assert now == ("2" if promoted else "1")
    latest = client.search_runs([exp.experiment_id], order_by=["attributes.start_time DESC"])[0]
    assert latest.data.tags["champion_version"] == now and latest.data.tags["gate.promoted"] == str(promoted).lower()
    assert latest.info.run_name.endswith("-dirty") and "params.yaml" in latest.data.tags["git_changed"]
