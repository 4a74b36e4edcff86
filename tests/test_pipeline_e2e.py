"""End to end: the real `dvc repro` on tiny params in a temporary git repo, tracked in MLflow.

The user's day: the first repro (with a bad flight dropped into the raw data; the shared repo's,
read here), then on a copy a second repro that does nothing, `dvc metrics show` as the headline,
and the robustness study: a forest change and the default as DVC experiments, named in MLflow
after the experiment and side by side with the baseline in `make exps`.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml

from pipeline.reports.headline import HEADLINE_KEYS, metrics_show_width
from pipeline.soak.scoring import poisson_upper
from conftest import TINY

STAGES = ("simulate", "ingest", "validate", "window", "weights", "augment", "pretrain", "fit", "baselines", "evaluate",
          "export", "profile", "simulate_tests", "generalize", "simulate_soak", "soak", "recovery", "report", "track")


@pytest.mark.slow
def test_dvc_repro_end_to_end(pipeline_repo):
    # The first repro (with a bad flight in the raw data) is the shared fixture's (conftest.py).
    project = pipeline_repo.path
    out1 = pipeline_repo.first_repro
    assert set(STAGES) == set(yaml.safe_load((project / "dvc.yaml").read_text())["stages"])
    for stage in STAGES:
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
    cm = np.array(metrics["confusion_matrix"])
    assert cm.shape == (7, 7) and cm.sum(axis=1).min() > 0            # every class among the test windows
    assert metrics["per_class_accuracy"] == pytest.approx((np.diag(cm) / cm.sum(axis=1)).tolist())
    assert metrics["balanced_accuracy"] == pytest.approx(np.mean(metrics["per_class_accuracy"]))
    assert metrics["balanced_accuracy"] > 1 / 7                        # better than chance, even this tiny
    # the per-window verdict's runs are not named false alarms; the alarm rule's are
    assert "false_alarms_per_hour" not in metrics and "false_alarms_per_hour" in metrics["alarm_rule"]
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
    assert gen["in_distribution_fresh_flights"] == TINY["generalize"]["in_distribution_flights"]
    assert "balanced_accuracy" in gen["in_distribution_fresh"]["lstm_rf"]
    assert "in_distribution_fresh" in (project / "reports/generalization.md").read_text()
    assert gen["real_logs"]["refused"] and "4 motors" in gen["real_logs"]["refused"][0]["reason"]

    # The soak: the detector and every baseline on healthy flight, the simulated hours among the conditions.
    soak = json.loads((project / "reports/soak.json").read_text())
    sim = soak["models"]["lstm_rf"]["conditions"]["simulated"]
    assert sim["flights"] == 2 and 0.005 < sim["hours"] < 0.02
    assert sim["false_alarms_per_hour_upper"] == pytest.approx(poisson_upper(sim["false_alarms"]) / sim["hours"])
    assert {"in_distribution_fresh", "heavy", "slow_motors", "noisy_gyro", "real_logs"} <= set(soak["conditions"])
    assert soak["conditions"]["real_logs"]["flights"] == 1     # the Typhoon H480 log; the quadrotor logs are refused
    assert set(soak["models"]) == set(json.loads((project / "reports/metrics.json").read_text()))
    assert "| lstm_rf |" in (project / "reports/soak.md").read_text()
    assert (project / "reports/soak_worst.png").stat().st_size > 1000
    # The closed loop: each scenario of the tiny params flown under each policy, the headline's survival
    # rates the report's, the one healthy flight never reallocated.
    rec = json.loads((project / "reports/recovery.json").read_text())
    scenarios = yaml.safe_load((project / "params.yaml").read_text())["recovery"]["scenarios"]
    assert set(scenarios) <= set(rec["survival"]) and rec["faulty_flights"] == len(scenarios)
    assert set(rec["survival"]["hexa_hover_stop"]) == {"none", "hexfdi", "oracle_0", "oracle_200"}
    assert rec["healthy"]["flights"] == 1 and rec["healthy"]["reallocated"] == 0
    head = json.loads((project / "reports/headline.json").read_text())
    assert head["surv_hexfdi"] == pytest.approx(rec["headline"]["survival_hexfdi"], abs=5e-5)
    assert head["surv_oracle0"] == pytest.approx(rec["headline"]["survival_oracle_0"], abs=5e-5)
    assert head["soak_h"] == pytest.approx(soak["models"]["lstm_rf"]["all"]["hours"], abs=0.01)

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


@pytest.mark.slow
def test_second_repro_and_the_study_as_dvc_experiments(pipeline_repo, tmp_path):
    """On a copy: `dvc repro` again does nothing; `dvc metrics show` is the headline; a forest
    change would rerun fit and later stages (not pretrain, not the simulations). Then the robustness
    study: a bad variant refused before anything runs; the default and the forest change each a
    DVC experiment (`dvc exp run --temp`) and an MLflow run named after it, the forest's model
    version behind the study model's gate, the shipped champion untouched; `make exps`' table
    (python -m pipeline.reports.exps) fits an 80- and a 120-column terminal with the headline and the
    changed params; `dvc metrics show` fits 200; a second study replaces its experiments."""
    repo = pipeline_repo.copy(tmp_path / "hexfdi")
    git = lambda *a: subprocess.run(["git", *a], cwd=repo.path, check=True, capture_output=True)
    out2 = repo.run("dvc", "repro")
    assert "Running stage" not in out2, out2
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "baseline")

    shown = json.loads(repo.run("dvc", "metrics", "show", "--json"))
    files = next(iter(shown.values()))["data"]
    assert list(files) == ["reports/headline.json"]
    headline = json.loads((repo.path / "reports/headline.json").read_text())
    assert sorted(files["reports/headline.json"]["data"]) == sorted(k for k in HEADLINE_KEYS if headline[k] is not None)
    assert metrics_show_width(headline) <= 200

    # A forest change: fit's params are the one thing DVC finds changed (what reads the forest follows
    # once fit has run: the forest experiment's dvc.lock below).
    params = yaml.safe_load((repo.path / "params.yaml").read_text())
    n = params["fit"]["n_estimators"]
    forest = {**params, "fit": {**params["fit"], "n_estimators": n + 1}}
    (repo.path / "params.yaml").write_text(yaml.safe_dump(forest, sort_keys=False))
    assert re.findall(r"Running stage '(\w+)'", repo.run("dvc", "repro", "--dry")) == ["fit", "track"]
    git("checkout", "--", "params.yaml")

    # The study's variants: the default and the same forest change.
    params["study"]["variants"] = {"default": {}, "forest": {"fit.n_estimators": n + 1}, "typo": {"alarm.kk": 1}}
    (repo.path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = repo.run("dvc", "status")                                    # track logs every param to MLflow
    assert re.findall(r"^(\w+):", status, re.M) == ["track"], status
    assert re.findall(r"Running stage '(\w+)'", repo.run("dvc", "repro")) == ["track"]
    git("add", "-A")
    git("commit", "-qm", "three variants")

    # a variant naming no param is refused before anything runs
    bad = subprocess.run([sys.executable, "-m", "pipeline.stages.study"], cwd=repo.path, env=repo.env,
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "study.variants.typo.alarm.kk" in bad.stderr, bad.stderr[-2000:]
    del params["study"]["variants"]["typo"]
    (repo.path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git("commit", "-qam", "two variants")
    before = (repo.path / "params.yaml").read_text()
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{repo.path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    champion = client.get_model_version_by_alias("hexfdi-detector", "champion").version

    out = repo.run(sys.executable, "-m", "pipeline.stages.study")
    assert "2 of 2 variants" in out, out[-3000:]
    assert (repo.path / "params.yaml").read_text() == before      # the workspace's params are untouched
    study = json.loads((repo.path / "reports/study.json").read_text())
    rows = study["rows"]
    assert set(rows) == {"default", "forest"} and not study["errors"]
    assert rows["default"]["k"] == rows["forest"]["k"] == params["alarm"]["k"]
    assert rows["default"]["bacc_test"] == headline["bacc_test"]   # the default experiment is the workspace's run
    assert "| forest | fit.n_estimators=" in (repo.path / "reports/study.md").read_text()

    # the experiments are DVC's (dvc exp show, with the variant's param) ...
    exps = json.loads(repo.run("dvc", "exp", "show", "--json"))
    shown = {e["name"]: e for base in exps for exp in (base.get("experiments") or []) for e in exp.get("revs", [])}
    assert {"study-default", "study-forest"} <= set(shown), sorted(shown)
    assert shown["study-forest"]["data"]["params"]["params.yaml"]["data"]["fit"]["n_estimators"] == n + 1
    # the forest experiment reran fit and the stages that read the forest, on the test sets simulated once:
    # their lock entries differ from the baseline's, the simulations', data preparation's and pretrain's do not
    lock = lambda rev: yaml.safe_load(repo.run("git", "show", f"{rev}:dvc.lock"))["stages"]
    base, forest_lock = lock("HEAD"), lock(shown["study-forest"]["rev"])
    reran = {stage for stage in base if base[stage] != forest_lock.get(stage)}
    assert {"fit", "evaluate", "export", "profile", "generalize", "soak", "recovery", "report", "track"} <= reran, reran
    assert not reran & {"simulate", "ingest", "validate", "window", "weights", "augment", "pretrain", "baselines",
                        "simulate_tests", "simulate_soak"}, reran
    # DVC's default table shows every param and dependency (why make exps has its own table)
    data = exps[0]["data"]
    assert len(data["metrics"]) == 1 and len(data["params"]["params.yaml"]["data"]) > 10
    # ... and MLflow's: runs named after them, with the experiment's params and the changed file
    exp = client.get_experiment_by_name("hexfdi")
    runs = client.search_runs([exp.experiment_id])
    assert len(runs) == 1 + 1 + 2     # the first repro, the repro of the study's params, the two variants
    study_runs = {r.info.run_name: r for r in runs}
    run = study_runs["study-forest"]
    assert run.data.tags["dvc_exp_name"] == "study-forest"
    assert run.data.params["fit.n_estimators"] == str(n + 1) and "params.yaml" in run.data.tags["git_changed"]
    assert run.data.params["track.model_name"] == "hexfdi-detector-study"
    # the variants' models are registered apart from the shipped one, the forest's behind that model's gate
    v2 = client.get_model_version("hexfdi-detector-study", "2")
    assert v2.run_id == run.info.run_id and v2.tags["gate.champion_version"] == "1"
    promoted = v2.tags["gate.promoted"] == "true"
    now = str(client.get_model_version_by_alias("hexfdi-detector-study", "champion").version)
    assert now == ("2" if promoted else "1") and run.data.tags["gate.promoted"] == str(promoted).lower()
    assert client.get_model_version_by_alias("hexfdi-detector", "champion").version == champion   # not moved

    # make exps' table fits an 80- and a 120-column terminal, nothing cut: every headline number and
    # the changed params a row, no dependency; the workspace, the baseline and the experiments the columns.
    for columns in (80, 120):
        table = subprocess.run([sys.executable, "-m", "pipeline.reports.exps"], cwd=repo.path, capture_output=True,
                               text=True, env={**repo.env, "COLUMNS": str(columns)}, check=True).stdout
        lines = table.splitlines()
        assert max(len(line) for line in lines) <= columns, table
        assert "…" not in table and "not shown" not in table, table
        labels = {line.split()[0] for line in lines if line.strip() and not line.startswith("-")}
        assert {k for k in HEADLINE_KEYS if headline[k] is not None} <= labels, labels
        assert {"fit.n_estimators", "track.model_name"} <= labels and not any("/" in label for label in labels), labels
        names = [n for line in lines if line.startswith("Experiment ") for n in line.split()[1:]]
        assert len(names) == 4 and names[0] == "workspace" and names.count("study-forest") == 1, table

    # a second study on the same commit replaces its experiments instead of failing on their names
    # (the default one alone)
    params["study"]["variants"] = {"default": {}}
    (repo.path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    out = repo.run(sys.executable, "-m", "pipeline.stages.study")
    assert "1 of 1 variants" in out, out[-3000:]
    study = json.loads((repo.path / "reports/study.json").read_text())
    assert set(study["rows"]) == {"default"} and not study["errors"]
    assert study["rows"]["default"]["bacc_test"] == headline["bacc_test"]
    revs = [e["name"] for base in json.loads(repo.run("dvc", "exp", "show", "--json"))
            for exp in (base.get("experiments") or []) for e in exp.get("revs", [])]
    assert revs.count("study-default") == 1 and "study-forest" in revs, revs   # the other one is kept
