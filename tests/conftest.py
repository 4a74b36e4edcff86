"""Shared fixtures: short, quiet simulator settings so the suite stays fast on 2 cores, and the
tiny-params pipeline repo that the end-to-end tests share (one `dvc repro` per test run, whatever
the number of xdist workers: tests/pipeline_build.py, tests/shared_build.py)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import sys
from dataclasses import dataclass
from pathlib import Path

import pipeline_build
import pytest
import shared_build
from pipeline_build import TINY, merged, repo_env, run_checked  # noqa: F401  (tests import them from here)

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")

# Short flights: ~1.3 s climb to 2 m, 1 s settle, fault 1 s into the mission part.
QUICK_SIM = {
    "seed": 7,
    "airframe": "typhoon_h480",
    "flights_per_motor": 1,
    "healthy_flights": 1,
    "mission": {
        "altitude_m": [2.0, 2.0],
        "onset_s": [1.0, 1.0],
        "post_fault_s": 1.5,
        "payload_kg": [0.0, 0.0],
        "weights": {"hover": 1.0},
    },
}
CALM = {"wind": {"mean_max_ms": 0.0, "turbulence_std_ms": 0.0, "gust_probability": 0.0}}


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def train_small_detector(train_dir: Path, path: Path, sim: dict, flights: int, seed: int, max_epochs: int,
                         n_estimators: int) -> Path:
    """A small real LSTM (16 units) + forest detector on ``flights`` simulated flights of ``sim``
    (written to ``train_dir``), windows of 3 steps, exported to ``path`` with the alarm rule k 3."""
    from pipeline.models.export import export_detector
    from pipeline.models.hybrid import LstmForestDetector
    from pipeline.models.lstm import LstmForecaster
    from pipeline.prep.windowing import Normalizer, make_windows, normalize_windows
    from pipeline.sim.dataset import simulate_dataset, write_dataset
    from pipeline.sources.csv_flights import read_csv_folder

    train = write_dataset(simulate_dataset(sim, flights=flights, seed=seed), train_dir)
    table = read_csv_folder(train_dir).table
    w = make_windows(table, train["flight_id"], 3)
    norm = Normalizer.fit(w.X)
    wn = normalize_windows(w, norm)
    f = LstmForecaster(hidden_size=16, max_epochs=max_epochs, batch_size=64).fit(wn.X, wn.X_next, w.flight,
                                                                                progress=False)
    det = LstmForestDetector(f, n_estimators=n_estimators, seed=0).fit(wn.X, wn.y)
    export_detector(det, norm, 3, "typhoon_h480", 6, path, alarm={"k": 3})
    return path


@pytest.fixture
def quick_sim() -> dict:
    return merged(QUICK_SIM)


@pytest.fixture
def calm_sim() -> dict:
    return merged(QUICK_SIM, CALM)


# ---------------------------------------------------------------------------------------------
# The pipeline on tiny params in a temporary git repo, built once per test run (tests/pipeline_build.py),
# in the background from the run's start when the run holds a test that uses it. The shared repo is
# read-only: a test that runs anything in it works on a copy (`PipelineRepo.copy`), so neither test
# order nor the xdist worker a test lands on ever matters.

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TESTS = Path(__file__).resolve().parent


@dataclass
class PipelineRepo:
    """A temporary git repo holding the project with tiny params, after its first `dvc repro`."""

    path: Path
    env: dict  # for subprocesses: the venv first on PATH, the repo's own `pipeline` package, no MLFLOW_TRACKING*/DVC_*
    first_repro: str  # what the first `dvc repro` printed

    def run(self, *cmd: str) -> str:
        return run_checked(list(cmd), self.path, self.env)

    def copy(self, dst: Path) -> "PipelineRepo":
        """A full copy (git, DVC cache, outputs, mlflow.db) to change without touching this one."""
        shutil.copytree(self.path, dst, symlinks=True)
        return PipelineRepo(dst, repo_env(dst), self.first_repro)


def _uses(path: Path, fixture: str) -> bool:
    return path.suffix == ".py" and fixture in path.read_text(errors="replace")


def _runs_tests_using(config, fixture: str) -> bool:
    """Whether this run (its paths and -m expression) may hold a test that takes ``fixture``: the
    background build starts only then (a test that needs it anyway builds it on first use)."""
    if config.option.collectonly or "not slow" in (config.option.markexpr or ""):
        return False
    paths = [Path(str(a).split("::")[0]) for a in config.args] or [TESTS]
    for p in paths:
        p = p if p.is_absolute() else Path(config.invocation_params.dir) / p
        files = sorted(p.rglob("test_*.py")) if p.is_dir() else [p]
        if any(_uses(f, fixture) for f in files if f.exists()):
            return True
    return False


def pytest_configure(config):
    if hasattr(config, "workerinput"):      # an xdist worker: the controlling process started the builds
        return
    shared_build.shared_root()
    config._hexfdi_builds = []
    if _runs_tests_using(config, "pipeline_repo"):
        config._hexfdi_builds.append(shared_build.start("pipeline", [sys.executable, str(TESTS / "pipeline_build.py")]))


def pytest_unconfigure(config):
    if hasattr(config, "workerinput"):
        return
    for proc in getattr(config, "_hexfdi_builds", []):
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
    shutil.rmtree(shared_build.shared_root(), ignore_errors=True)


@pytest.fixture(scope="session")
def pipeline_repo() -> PipelineRepo:
    """The shared tiny pipeline repo (tests/pipeline_build.py), read-only: copy it to change it. Its
    MLflow store is the default sqlite one, <repo>/mlflow.db."""
    folder = shared_build.wait("pipeline", pipeline_build.build)
    dst = folder / "hexfdi"
    return PipelineRepo(dst, repo_env(dst), (folder / "first_repro.txt").read_text())
