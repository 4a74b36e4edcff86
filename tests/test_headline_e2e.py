"""The robustness study on the tiny-params pipeline: each variant a DVC experiment and an MLflow
run, a bad variant refused before anything runs, a second study replacing its experiments. (The
headline and `dvc exp show` are checked in tests/test_pipeline_e2e.py.)"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml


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

    # a second study on the same commit replaces its experiments instead of failing on their names
    # (the default one, which reruns nothing; the study block is no stage's param)
    params["study"]["variants"] = {"default": {}}
    (repo.path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    out = repo.run(sys.executable, "-m", "pipeline.stages.study")
    assert "1 of 1 variants" in out, out[-3000:]
    study = json.loads((repo.path / "reports/study.json").read_text())
    assert set(study["rows"]) == {"default"} and not study["errors"]
    assert study["rows"]["default"]["bacc_test"] == headline["bacc_test"]
    revs = [e["name"] for base in json.loads(repo.run("dvc", "exp", "show", "--json"))
            for exp in (base.get("experiments") or []) for e in exp.get("revs", [])]
    assert revs.count("study-default") == 1 and "study-alarm_k_plus_1" in revs, revs   # the other one is kept
