"""Tracking helpers: store location, flattening, the champion gate; run names, the experiment's
tags and what a run carries, through the MLflow client on a real sqlite store."""

from __future__ import annotations

import json
import subprocess
import warnings
from pathlib import Path
from types import SimpleNamespace

import mlflow.pyfunc
import numpy as np
import pytest

from pipeline.common.params import ParamError
from pipeline.ops.gate import GateConfig, GateInputs, champion_gate
from pipeline.ops.tracking import (
    HEADLINE_VIEW,
    ModelInputs,
    RunInputs,
    flatten,
    headline_metrics,
    headline_view_state,
    numeric_metrics,
    run_name,
    store_root,
    track_run,
    tracking_uri,
    ui_path,
    uncommitted_changes,
)
from pipeline.reports.headline import HEADLINE_KEYS


def test_store_root_escapes_dvc_temp_copies(monkeypatch, tmp_path):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    temp = tmp_path / "repo" / ".dvc" / "tmp" / "exps" / "tmpab12" 
    assert store_root(temp) == (tmp_path / "repo").resolve()
    assert store_root(tmp_path / "repo") == (tmp_path / "repo").resolve()
    assert tracking_uri(temp) == f"sqlite:///{(tmp_path / 'repo').resolve() / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert tracking_uri(temp) == "http://127.0.0.1:5999"


def test_flatten_and_numeric_metrics():
    assert flatten({"a": {"b": 1, "c": {"d": [1, 2]}}, "e": None}) == {"a.b": 1, "a.c.d": [1, 2], "e": None}
    m = numeric_metrics({"m": {"acc": 0.9, "per_class": [1.0, None, 0.5], "name": "x", "flag": True, "nan": float("nan")}})
    assert m == {"m.acc": 0.9, "m.per_class.0": 1.0, "m.per_class.2": 0.5}


def score(ba, fa=0.0, lat=0.05):
    return {"balanced_accuracy": ba, "false_alarms_per_hour": fa, "latency_p50_ms": lat}


def test_champion_gate_margin_false_alarms_and_latency():
    cfg = GateConfig(balanced_accuracy_margin=0.01, latency_budget_ms=1.0)
    assert champion_gate(score(0.5), None, cfg) == (True, "first registered version; latency p50 0.0500 ms <= budget 1 ms")
    assert champion_gate(score(0.91), score(0.90), cfg)[0] is True
    assert champion_gate(score(0.895), score(0.90), cfg)[0] is True       # within the margin
    ok, why = champion_gate(score(0.88), score(0.90), cfg)
    assert not ok and "worse than margin 0.01" in why
    ok, why = champion_gate(score(0.95, fa=2.0), score(0.90, fa=1.0), cfg)
    assert not ok and "false alarms 2/h > champion 1/h" in why
    ok, why = champion_gate(score(0.95, lat=1.5), score(0.90), cfg)
    assert not ok and "budget" in why
    ok, why = champion_gate(score(0.95, lat=None), None, cfg)
    assert not ok and "latency unknown" in why
    # no margin: a tie passes (not worse), a loss fails; false alarms can be switched off
    assert champion_gate(score(0.90), score(0.90))[0] is True
    assert champion_gate(score(0.8999), score(0.90))[0] is False
    assert champion_gate(score(0.95, fa=3.0), score(0.9, fa=1.0), GateConfig(no_more_false_alarms=False))[0] is True
    assert champion_gate(score(0.95, fa=None), score(0.9, fa=1.0))[0] is True  # no healthy time: not comparable


def test_champion_gate_refuses_more_soak_false_alarms():
    """Better on the test flights, but more alarm events per hour on the soak's healthy flights."""
    new, old = {**score(0.95), "soak_false_alarms_per_hour": 1.5}, {**score(0.90), "soak_false_alarms_per_hour": 0.5}
    ok, why = champion_gate(new, old)
    assert not ok and "soak false alarms 1.5/h > champion 0.5/h" in why
    assert champion_gate({**new, "soak_false_alarms_per_hour": 0.5}, old)[0] is True
    assert champion_gate(new, old, GateConfig(no_more_soak_false_alarms=False))[0] is True
    assert champion_gate(new, {**old, "soak_false_alarms_per_hour": None})[0] is True   # no soak: not compared
    assert GateConfig.from_params({"no_more_soak_false_alarms": False}).no_more_soak_false_alarms is False


@pytest.mark.parametrize("bad, key", [({"balanced_accuracy_margin": -0.1}, "balanced_accuracy_margin"),
                                      ({"balanced_accuracy_margin": "x"}, "balanced_accuracy_margin"),
                                      ({"latency_budget_ms": 0}, "latency_budget_ms"),
                                      ({"no_more_false_alarms": "yes"}, "no_more_false_alarms"),
                                      ({"no_more_soak_false_alarms": 1}, "no_more_soak_false_alarms"),
                                      ({"margin": 0.1}, "margin")])
def test_gate_params_are_checked(bad, key):
    with pytest.raises(ParamError, match=key):
        GateConfig.from_params(bad)
    assert GateConfig.from_params(None) == GateConfig()


# ---------------------------------------------------------------------------------------------
# Run names, the experiment's tags and what a run carries.


def _git_repo(path: Path) -> Path:
    """A git repo with a pipeline input (code), a git-tracked pipeline output and dvc.lock."""
    (path / "pipeline").mkdir(parents=True)
    (path / "pipeline/stage.py").write_text("x = 1\n")
    (path / "reports").mkdir()
    (path / "reports/metrics.json").write_text("{}\n")
    (path / "dvc.lock").write_text("schema: '2.0'\n")
    (path / "dvc.yaml").write_text("stages:\n  s:\n    cmd: python -m pipeline.stage\n    deps:\n      - pipeline\n"
                                   "    outs:\n      - reports/metrics.json:\n          cache: false\n"
                                   "    plots:\n      - reports/plots:\n          cache: false\n")
    git = lambda *a: subprocess.run(["git", *a], cwd=path, check=True, capture_output=True)
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    return path


def _short(path: Path) -> str:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=path, capture_output=True, text=True,
                          check=True).stdout.strip()[:7]


def test_run_name_says_what_ran(tmp_path):
    repo = _git_repo(tmp_path / "repo")
    short = _short(repo)
    assert run_name(repo, env={}) == f"repro-{short}" and uncommitted_changes(repo) == []
    # what `dvc repro` writes does not make a run dirty: dvc.lock, outputs (git-tracked or not)
    (repo / "dvc.lock").write_text("schema: '2.0'\nstages: {}\n")
    (repo / "reports/metrics.json").write_text('{"a": 1}\n')
    (repo / "reports/plots").mkdir()
    (repo / "reports/plots/p.csv").write_text("x\n")
    (repo / "notes.txt").write_text("untracked\n")
    (repo / "reports/.gitignore").write_text("/cached.bin\n")    # DVC lists a cached output beside it
    subprocess.run(["git", "add", "reports/.gitignore"], cwd=repo, check=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "ignore"], cwd=repo,
                   check=True)
    short = _short(repo)
    (repo / "reports/.gitignore").write_text("/cached.bin\n/other.bin\n")
    assert run_name(repo, env={}) == f"repro-{short}"
    # a changed input (code, params, data) does
    (repo / "pipeline/stage.py").write_text("x = 2\n")
    assert uncommitted_changes(repo) == ["pipeline/stage.py"]
    assert run_name(repo, env={}) == f"repro-{short}-dirty"
    # under `dvc exp run` the experiment's name (its commit holds the changes)
    assert run_name(repo, env={"DVC_EXP_NAME": "dingy-lure"}) == "dingy-lure"
    assert run_name(tmp_path / "not-a-repo", env={}) == "repro-unknown"
    assert uncommitted_changes(tmp_path / "not-a-repo") is None


def test_headline_metrics_and_view():
    assert headline_metrics({"bacc_test": 0.97, "npz_bytes": 90366, "real_fa": None, "flag": True,
                             "fa_per_h": float("nan")}) == {"headline.bacc_test": 0.97,
                                                            "headline.npz_bytes": 90366.0}
    view = headline_view_state(["npz_bytes", "bacc_test"])
    assert view["selectedColumns"][:2] == ["metrics.`headline.bacc_test`", "metrics.`headline.npz_bytes`"]
    assert "tags.`champion_version`" in view["selectedColumns"] and view["columnOrder"] == view["selectedColumns"]
    assert set(view["columnWidths"]) == set(view["selectedColumns"]) - {"attributes.`Models`"}
    assert ui_path("7") == f"#/experiments/7/runs?viewStateShareKey={HEADLINE_VIEW}&workflowType=machine_learning"


class _Detector:
    classes_ = np.array([0, 1, 2])


with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r"(?s).*Add type hints to the `predict` method")

    class EchoDetector(mlflow.pyfunc.PythonModel):
        """A stand-in for the registered detector: a window's class is its last roll rate, rounded."""

        def load_context(self, context):
            self.window_length, self.context, self.detector = 4, None, _Detector()

        def predict_proba(self, model_input):
            X = np.asarray(model_input["windows"])
            return np.eye(3)[np.clip(np.rint(X[:, -1, 0]).astype(int), 0, 2)]

        def predict(self, context, model_input, params=None):
            return np.argmax(self.predict_proba(model_input), axis=1)


def _windows(L, flights, context=None):
    """A healthy flight ``h`` and a flight ``f`` whose motor 1 fails at step 10 (20 steps each)."""
    y = np.concatenate([np.zeros(20), (np.arange(20) >= 10).astype(float)]).astype(int)
    X = np.zeros((40, L, 6), np.float32)
    X[:, -1, 0] = y
    w = SimpleNamespace(X=X, C=np.zeros((40, 0), np.float32), y=y, flight=np.repeat(["h", "f"], 20),
                        step=np.tile(np.arange(20), 2))
    keep = np.isin(w.flight, flights)
    return SimpleNamespace(**{k: v[keep] for k, v in vars(w).items()})


def _track(repo: Path, headline: dict, model_name: str = "det", model_sha256: str | None = None):
    import mlflow

    run = RunInputs(root=repo, experiment="hexfdi", params={"fit": {"n_estimators": 5}, "window": {"P": 3}},
                    metrics={"eval": {"lstm_rf": {"balanced_accuracy": headline["bacc_test"]}}},
                    curves={"pretrain.val_loss": [(0, 1.0), (1, 0.5)]}, reports_dir=repo / "reports",
                    headline=headline)
    model = ModelInputs(log_detector=lambda: mlflow.pyfunc.log_model(name="detector", python_model=EchoDetector(),
                                                                     registered_model_name=model_name,
                                                                     pip_requirements=["numpy"]),
                        model_name=model_name, model_sha256=model_sha256)
    gate = GateInputs(windows_of=_windows, test_flights=["h", "f"], n_classes=3,
                      config=GateConfig(latency_budget_ms=1.0), alarm={"k": 3}, latency_p50_ms=0.04)
    return track_run(run, model, gate)


def test_track_run_names_tags_and_headline_in_mlflow(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("DVC_EXP_NAME", raising=False)
    monkeypatch.chdir(tmp_path)
    repo = _git_repo(tmp_path / "repo")
    uri = f"sqlite:///{repo / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    exp_id = client.create_experiment("hexfdi")          # an existing experiment without the tags
    head = {"bacc_test": 0.9743, "fa_per_h": 0.0, "npz_bytes": 90366, "real_fa": None}

    first = _track(repo, head)
    exp = client.get_experiment(exp_id)
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    note = exp.tags["mlflow.note.content"]
    assert "repro-<short commit>" in note and ui_path(exp_id) in note
    assert all(f"`{k}`" in note for k in HEADLINE_KEYS)
    view = json.loads(exp.tags[f"mlflow.sharedViewState.{HEADLINE_VIEW}"])
    assert view == headline_view_state(head)

    run = client.get_run(first["run_id"])
    assert run.info.run_name == first["run_name"] == f"repro-{_short(repo)}"
    m = run.data.metrics
    assert {k for k in m if k.startswith("headline.")} == {"headline.bacc_test", "headline.fa_per_h",
                                                           "headline.npz_bytes"}   # the None is left out
    assert m["headline.npz_bytes"] == 90366 and m["eval.lstm_rf.balanced_accuracy"] == 0.9743
    assert [p.value for p in client.get_metric_history(run.info.run_id, "pretrain.val_loss")] == [1.0, 0.5]
    assert run.data.params["fit.n_estimators"] == "5"
    t = run.data.tags
    assert (t["champion_version"], t["model_version"], t["gate.promoted"]) == ("1", "1", "true")
    assert t["gate.reason"].startswith("first registered version") and t["git_dirty"] == "false"
    assert first["ui_path"] == ui_path(exp_id)

    # An uncommitted code change: a -dirty run; the same detector on the same windows is promoted
    # (a tie), and the run says so.
    (repo / "pipeline/stage.py").write_text("x = 2\n")
    second = _track(repo, {**head, "bacc_test": 0.95})
    run2 = client.get_run(second["run_id"])
    assert run2.info.run_name == f"repro-{_short(repo)}-dirty"
    t2 = run2.data.tags
    assert t2["git_dirty"] == "true" and t2["git_changed"] == "pipeline/stage.py"
    assert (t2["model_version"], t2["gate.champion_version"]) == ("2", "1")
    assert t2["champion_version"] == str(client.get_model_version_by_alias("det", "champion").version)
    assert t2["gate.promoted"] == str(second["promoted"]).lower() and t2["gate.reason"] == second["reason"]
    assert run2.data.metrics["headline.bacc_test"] == 0.95
    # the experiment's tags are not rewritten when they are already right
    assert client.get_experiment(exp_id).tags == exp.tags
    runs = client.search_runs([exp_id], order_by=["metrics.`headline.bacc_test` DESC"])
    assert [r.info.run_name for r in runs] == [run.info.run_name, run2.info.run_name]


def test_artifacts_sha256_is_the_content_of_the_artifacts(tmp_path):
    from pipeline.ops.tracking import artifacts_sha256

    for d in ("a", "b"):
        (tmp_path / d / "det").mkdir(parents=True)
        (tmp_path / d / "det" / "forest.npz").write_bytes(b"trees")
        (tmp_path / d / "norm.json").write_text("{}")
    arts = lambda d: {"detector": tmp_path / d / "det", "norm": tmp_path / d / "norm.json"}
    assert artifacts_sha256(arts("a")) == artifacts_sha256(arts("b"))        # where they are does not count
    (tmp_path / "b" / "det" / "forest.npz").write_bytes(b"trees!")
    assert artifacts_sha256(arts("a")) != artifacts_sha256(arts("b"))
    (tmp_path / "b" / "det" / "forest.npz").write_bytes(b"trees")
    (tmp_path / "b" / "det" / "extra.json").write_text("1")                 # one more file is another model
    assert artifacts_sha256(arts("a")) != artifacts_sha256(arts("b"))


def test_a_champion_with_the_same_artifacts_is_not_scored_again(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)
    repo = _git_repo(tmp_path / "repo")
    uri = f"sqlite:///{repo / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    head = {"bacc_test": 0.97}
    first = _track(repo, head, model_sha256="a" * 64)
    assert client.get_model_version("det", "1").tags["model_sha256"] == "a" * 64
    same = _track(repo, head, model_sha256="a" * 64)
    assert same["promoted"] and "the champion v1 is this model" in same["reason"]
    assert same["champion"] == {k: v for k, v in same["challenger"].items() if k != "latency_p50_ms"}
    other = _track(repo, head, model_sha256="b" * 64)          # another model: the champion (v2) is scored
    assert "is this model" not in other["reason"] and other["previous_champion_version"] == "2"
    assert other["champion"]["balanced_accuracy"] == first["challenger"]["balanced_accuracy"]
