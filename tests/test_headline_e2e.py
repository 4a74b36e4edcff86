"""Results a person can read, on the tiny-params pipeline: `dvc metrics show` is the headline;
two experiments side by side (`make exps`: python -m pipeline.reports.exps) fit an 80- and a
120-column terminal; the experiment's MLflow run is named after it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from pipeline.reports.headline import HEADLINE_KEYS, metrics_show_width


@pytest.mark.slow
def test_metrics_and_experiments_fit_a_terminal(pipeline_repo, tmp_path):
    repo = pipeline_repo.copy(tmp_path / "hexfdi")   # dvc exp run changes the workspace
    git = lambda *a: subprocess.run(["git", *a], cwd=repo.path, check=True, capture_output=True)
    repo.run("dvc", "repro")                          # whatever the shared repo's last test left
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "baseline")

    shown = json.loads(repo.run("dvc", "metrics", "show", "--json"))
    files = next(iter(shown.values()))["data"]
    assert list(files) == ["reports/headline.json"]
    headline = json.loads((repo.path / "reports/headline.json").read_text())
    assert sorted(files["reports/headline.json"]["data"]) == sorted(k for k in HEADLINE_KEYS if headline[k] is not None)

    n = yaml.safe_load((repo.path / "params.yaml").read_text())["fit"]["n_estimators"]
    out = repo.run("dvc", "exp", "run", "-S", f"fit.n_estimators={n + 1}")
    assert "Running stage 'track'" in out

    # The default table shows every param and dependency (why make exps has its own table) ...
    exps = json.loads(repo.run("dvc", "exp", "show", "--json"))
    data = exps[0]["data"]
    assert len(data["metrics"]) == 1 and len(data["params"]["params.yaml"]["data"]) > 10
    # ... make exps' table fits an 80- and a 120-column terminal, nothing cut: every headline number and
    # the changed param a row, no dependency; the workspace, the baseline and the experiment the columns.
    name = json.loads((repo.path / "reports/mlflow.json").read_text())["run_name"]
    for columns in (80, 120):
        table = subprocess.run([sys.executable, "-m", "pipeline.reports.exps"], cwd=repo.path, capture_output=True,
                               text=True, env={**repo.env, "COLUMNS": str(columns)}, check=True).stdout
        lines = table.splitlines()
        assert max(len(line) for line in lines) <= columns, table
        assert "…" not in table and "not shown" not in table, table
        labels = {line.split()[0] for line in lines if line.strip() and not line.startswith("-")}
        assert {k for k in HEADLINE_KEYS if headline[k] is not None} <= labels, labels
        assert "fit.n_estimators" in labels and not any("/" in label for label in labels), labels
        names = [n for line in lines if line.startswith("Experiment ") for n in line.split()[1:]]
        assert len(names) == 3 and names[0] == "workspace" and names.count(name) == 1, table
    assert metrics_show_width(headline) <= 200

    # Its MLflow run carries the experiment's name.
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{repo.path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    exp = client.get_experiment_by_name("hexfdi")
    latest = client.search_runs([exp.experiment_id], order_by=["attributes.start_time DESC"])[0]
    assert latest.info.run_name == name == latest.data.tags["dvc_exp_name"]


@pytest.mark.slow
def test_the_study_runs_each_variant_as_a_dvc_experiment(pipeline_repo, tmp_path):
    repo = pipeline_repo.copy(tmp_path / "hexfdi")
    git = lambda *a: subprocess.run(["git", *a], cwd=repo.path, check=True, capture_output=True)
    params = yaml.safe_load((repo.path / "params.yaml").read_text())
    k = params["alarm"]["k"]
    params["study"]["variants"] = {"default": {}, "alarm_k_plus_1": {"alarm.k": k + 1}, "typo": {"alarm.kk": 1}}
    (repo.path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    repo.run("dvc", "repro")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "baseline")

    # a variant naming no param is refused before anything runs
    bad = subprocess.run([sys.executable, "-m", "pipeline.stages.study"], cwd=repo.path, env=repo.env,
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode != 0 and "study.variants.typo.alarm.kk" in bad.stderr, bad.stderr[-2000:]
    del params["study"]["variants"]["typo"]
    (repo.path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git("commit", "-qam", "two variants")
    before = (repo.path / "params.yaml").read_text()

    out = repo.run(sys.executable, "-m", "pipeline.stages.study")
    assert "2 of 2 variants" in out, out[-3000:]
    assert (repo.path / "params.yaml").read_text() == before      # the workspace's params are untouched
    study = json.loads((repo.path / "reports/study.json").read_text())
    rows = study["rows"]
    assert set(rows) == {"default", "alarm_k_plus_1"} and not study["errors"]
    assert rows["default"]["k"] == k and rows["alarm_k_plus_1"]["k"] == k + 1
    headline = json.loads((repo.path / "reports/headline.json").read_text())
    assert rows["default"]["bacc_test"] == headline["bacc_test"]   # the default experiment is the workspace's run
    assert "| alarm_k_plus_1 | alarm.k=" in (repo.path / "reports/study.md").read_text()

    # the experiments are DVC's (dvc exp show) and MLflow's (a run named after the one that trained;
    # the default reran nothing, its run is the workspace's repro)
    names = {e["name"] for base in json.loads(repo.run("dvc", "exp", "show", "--json"))
             for exp in (base.get("experiments") or []) for e in exp.get("revs", [])}
    assert {"study-default", "study-alarm_k_plus_1"} <= names, names
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{repo.path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    runs = client.search_runs([client.get_experiment_by_name("hexfdi").experiment_id])
    assert "study-alarm_k_plus_1" in {r.info.run_name for r in runs}

    # a second study replaces its experiments instead of failing on their names
    repo.run(sys.executable, "-m", "pipeline.stages.study")
