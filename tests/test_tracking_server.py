"""MLflow on a tracking server with a real database (PostgreSQL) instead of the embedded sqlite file.

A throwaway PostgreSQL cluster (the distribution's server binaries; run as the ``postgres`` user
when the tests run as root) and ``mlflow server`` on it listen on 127.0.0.1 on free ports. The
track stage runs in a copy of the shared tiny pipeline repo (conftest.py) with
``MLFLOW_TRACKING_URI=http://127.0.0.1:PORT``; then, through ``MlflowClient`` against the server:
the run with its params, metrics and artifacts, the registered model version with its ``gate.*``
tags, and the ``champion`` alias. The rows must be in PostgreSQL, and the repo's default store
(``<repo>/mlflow.db``, still the default without the variable) must not have the run.

Skipped when no PostgreSQL server binaries are found, unless ``$CI`` is set (``.ci/run`` sets it
and installs the ``postgresql`` package when missing): then it fails.
"""

from __future__ import annotations

import json
import os
import pwd
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
import urllib.request
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

BIN = Path(sys.executable).parent
PG_OS_USER = "postgres"  # PostgreSQL refuses to run as root; as root we run it as this user
PG_USER = PG_DB = "mlflow"  # the cluster's superuser (trust auth on 127.0.0.1) and the server's database
HEALTH_TIMEOUT_S = 180  # a fresh database: migrations and imports took ~75 s with the 2 cores busy
LOCAL = "127.0.0.1"


def _pg_bindir() -> Path | None:
    """The newest /usr/lib/postgresql/<version>/bin holding initdb (Debian), else initdb on PATH."""
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"),
                   key=lambda p: int(p.parts[-3]) if p.parts[-3].isdigit() else -1)
    if found:
        return found[-1].parent
    on_path = shutil.which("initdb")
    return Path(on_path).parent if on_path else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((LOCAL, 0))
        return s.getsockname()[1]


def _no_proxy(env: dict) -> dict:
    """Requests to 127.0.0.1 must never go through an HTTP proxy set for the machine."""
    hosts = f"{LOCAL},localhost"
    for k in ("NO_PROXY", "no_proxy"):
        env[k] = f"{env[k]},{hosts}" if env.get(k) else hosts
    return env


def _tail(path: Path, n: int = 4000) -> str:
    return path.read_text(errors="replace")[-n:] if path.exists() else f"({path} not written)"


@dataclass
class Postgres:
    port: int
    log: Path

    @property
    def url(self) -> str:
        # The driver is named: SQLAlchemy 2.1 maps a bare postgresql:// to psycopg 3, the project ships psycopg2.
        return f"postgresql+psycopg2://{PG_USER}@{LOCAL}:{self.port}/{PG_DB}"

    def query(self, sql: str, args: tuple = (), dbname: str = PG_DB) -> list[tuple]:
        import psycopg2

        conn = psycopg2.connect(host=LOCAL, port=self.port, user=PG_USER, dbname=dbname)
        try:
            conn.autocommit = True
            with conn.cursor() as cur:
                cur.execute(sql, args)
                return cur.fetchall() if cur.description else []
        finally:
            conn.close()


@pytest.fixture(scope="module")
def postgres():
    """A fresh PostgreSQL cluster on 127.0.0.1:<free port>, its socket and data in a temp dir;
    stopped and removed afterwards, whatever happened."""
    bindir = _pg_bindir()
    if bindir is None:
        msg = "no PostgreSQL server binaries (initdb) in /usr/lib/postgresql/*/bin or on PATH"
        if os.environ.get("CI"):
            pytest.fail(f"{msg}; in CI they must be there (.ci/run installs the 'postgresql' package)")
        pytest.skip(f"{msg}; install the 'postgresql' package to run this test")

    as_root = os.geteuid() == 0
    if as_root:
        try:
            owner = pwd.getpwnam(PG_OS_USER)
        except KeyError:
            pytest.fail(f"running as root but there is no '{PG_OS_USER}' user to run PostgreSQL as")
        runuser = shutil.which("runuser") or "/usr/sbin/runuser"

    def pg(*cmd: str) -> list[str]:
        return [runuser, "-u", PG_OS_USER, "--", *cmd] if as_root else list(cmd)

    # Not under pytest's basetemp: that is mode 0700 and root's, the postgres user could not enter it.
    tmp = Path(tempfile.mkdtemp(prefix="hexfdi-pg-"))
    data, log = tmp / "data", tmp / "postgres.log"
    if as_root:
        os.chown(tmp, owner.pw_uid, owner.pw_gid)
    port = _free_port()
    env = {**os.environ, "LC_ALL": "C"}
    run = lambda cmd, timeout: subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=timeout)
    try:
        r = run(pg(str(bindir / "initdb"), "-D", str(data), "-U", PG_USER, "--auth=trust", "--encoding=UTF8",
                   "--locale=C", "--no-sync"), 120)
        assert r.returncode == 0, f"initdb failed:\n{r.stdout}{r.stderr}"
        with open(data / "postgresql.conf", "a") as f:  # a test cluster: local only, no durability
            f.write(f"\nlisten_addresses = '{LOCAL}'\nport = {port}\nunix_socket_directories = '{tmp}'\n"
                    "fsync = off\nsynchronous_commit = off\nfull_page_writes = off\n")
        r = run(pg(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "start"), 90)
        assert r.returncode == 0, f"pg_ctl start failed:\n{r.stdout}{r.stderr}\n{_tail(log)}"
        server = Postgres(port, log)
        server.query(f"CREATE DATABASE {PG_DB}", dbname="postgres")
        yield server
    finally:
        if (data / "postmaster.pid").exists():
            r = run(pg(str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "-t", "60", "stop"), 90)
            if r.returncode != 0 and (data / "postmaster.pid").exists():  # the postmaster this fixture started
                os.kill(int((data / "postmaster.pid").read_text().split()[0]), signal.SIGQUIT)
        shutil.rmtree(tmp, ignore_errors=True)


def _wait_for_health(url: str, proc: subprocess.Popen, log: Path) -> None:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    deadline = time.monotonic() + HEALTH_TIMEOUT_S
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"mlflow server exited with code {proc.returncode}; its log:\n{_tail(log)}")
        try:
            with opener.open(f"{url}/health", timeout=5) as resp:
                if resp.status == 200:
                    return
        except OSError:  # refused, reset, timed out, HTTP error while starting
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"mlflow server at {url} did not answer /health within {HEALTH_TIMEOUT_S} s; "
                               f"its log:\n{_tail(log)}")
        time.sleep(0.5)


@pytest.fixture(scope="module")
def mlflow_server(postgres, tmp_path_factory):
    """``mlflow server`` on 127.0.0.1:<free port> with the PostgreSQL backend and proxied artifacts in
    a temp dir; yields (tracking URI, artifacts dir). Killed (its process group) afterwards."""
    tmp = tmp_path_factory.mktemp("mlflow-server")
    artifacts, log = tmp / "artifacts", tmp / "server.log"
    port = _free_port()
    url = f"http://{LOCAL}:{port}"
    env = _no_proxy({k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_TRACKING")})
    env["MLFLOW_DISABLE_TELEMETRY"] = "true"
    cmd = [str(BIN / "mlflow"), "server", "--backend-store-uri", postgres.url, "--artifacts-destination",
           str(artifacts), "--host", LOCAL, "--port", str(port), "--workers", "1"]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait_for_health(url, proc, log)
        yield url, artifacts
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)  # the server and its workers: the group this fixture started
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def _sqlite_run_ids(db: Path) -> set[str] | None:
    if not db.exists():
        return None
    with closing(sqlite3.connect(db)) as conn:
        return {row[0] for row in conn.execute("SELECT run_uuid FROM runs")}


@pytest.mark.slow
def test_track_stage_on_mlflow_server_with_postgres(pipeline_repo, mlflow_server, postgres, tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    uri, artifacts = mlflow_server
    repo = pipeline_repo.copy(tmp_path / "hexfdi")  # the shared repo's reports/mlflow.json stays as it is
    sqlite_before = _sqlite_run_ids(repo.path / "mlflow.db")

    env = _no_proxy({**repo.env, "MLFLOW_TRACKING_URI": uri})
    proc = subprocess.run([sys.executable, "-m", "pipeline.stages.track"], cwd=repo.path, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"track stage failed:\n{(proc.stdout + proc.stderr)[-6000:]}"

    tracked = json.loads((repo.path / "reports/mlflow.json").read_text())
    assert tracked["tracking_uri"] == uri
    params = yaml.safe_load((repo.path / "params.yaml").read_text())
    metrics = json.loads((repo.path / "reports/metrics.json").read_text())["lstm_rf"]
    name, version = tracked["model_name"], tracked["model_version"]
    alias = params.get("track", {}).get("champion_alias", "champion")

    # Everything back through the server.
    for k in ("NO_PROXY", "no_proxy"):
        monkeypatch.setenv(k, env[k])
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    run = client.get_run(tracked["run_id"])
    assert run.info.status == "FINISHED"
    assert run.data.params["fit.n_estimators"] == str(params["fit"]["n_estimators"])
    assert run.data.params["window.P"] == str(params["window"]["P"])
    assert run.data.metrics["eval.lstm_rf.balanced_accuracy"] == pytest.approx(metrics["balanced_accuracy"])
    assert len(client.get_metric_history(run.info.run_id, "pretrain.train_loss")) >= 1
    assert run.data.tags["git_commit"] != "unknown"
    # Artifacts: the server chose the location (proxied) and stored them in its artifacts destination.
    assert run.info.artifact_uri.startswith("mlflow-artifacts:"), run.info.artifact_uri
    assert "reports/metrics.json" in {a.path for a in client.list_artifacts(run.info.run_id, "reports")}
    assert list(artifacts.rglob("metrics.json")), f"no artifact files under {artifacts}"

    # The registered version, its gate tags and the champion alias (a fresh server: version 1 wins).
    mv = client.get_model_version(name, version)
    assert mv.run_id == run.info.run_id
    for key in ("challenger_balanced_accuracy", "champion_balanced_accuracy", "champion_version", "promoted",
                "reason", "test_windows"):
        assert f"gate.{key}" in mv.tags, key
    assert mv.tags["gate.promoted"] == "true" and mv.tags["gate.reason"].startswith("first registered version")
    assert int(mv.tags["gate.test_windows"]) > 0
    champ = client.get_model_version_by_alias(name, alias)
    assert str(champ.version) == version == tracked["champion_version"] and champ.run_id == run.info.run_id
    assert tracked["promoted"] is True

    # The rows are in PostgreSQL ...
    assert postgres.query("SELECT status FROM runs WHERE run_uuid = %s", (run.info.run_id,)) == [("FINISHED",)]
    assert postgres.query("SELECT count(*) FROM params WHERE run_uuid = %s", (run.info.run_id,))[0][0] > 10
    assert postgres.query("SELECT version FROM registered_model_aliases WHERE name = %s AND alias = %s",
                          (name, alias)) == [(int(version),)]
    # ... and not in the repo's default sqlite store (left exactly as the pipeline run wrote it).
    assert _sqlite_run_ids(repo.path / "mlflow.db") == sqlite_before
    assert sqlite_before is None or run.info.run_id not in sqlite_before
