"""Shared fixtures: short, quiet simulator settings so the suite stays fast on 2 cores, and the
tiny-params pipeline repo that the end-to-end tests share (one `dvc repro` per pytest run)."""

from __future__ import annotations

import copy
import os
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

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


def merged(*blocks: dict) -> dict:
    """Deep-merge parameter blocks (later wins)."""
    out: dict = {}
    for b in blocks:
        for k, v in b.items():
            if isinstance(v, dict) and isinstance(out.get(k), dict):
                out[k] = merged(out[k], v)
            else:
                out[k] = copy.deepcopy(v)
    return out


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
# The pipeline on tiny params in a temporary git repo, run once per pytest run (`dvc repro` takes
# a while even tiny). test_pipeline_e2e goes on to change and rerun it; any other test that
# writes to it must work on a copy (`PipelineRepo.copy`), so test order never matters.

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

TINY = {
    "simulate": {"flights_per_motor": 2, "healthy_flights": 3,
                 "mission": {"onset_s": [1.0, 2.0], "post_fault_s": 1.5, "altitude_m": [2.0, 3.0]}},
    "pretrain": {"hidden_size": 8, "max_epochs": 1, "batch_size": 64, "threads": 1},
    "fit": {"n_estimators": 5, "n_jobs": 1},
    "generalize": {"flights": 7, "in_distribution_flights": 7},
    "soak": {"hours": 0.01, "flight_s": [15.0, 25.0]},
    "recovery": {"flights_per_scenario": 1, "healthy_flights": 1, "healthy_flight_s": [5.0, 8.0], "post_fault_s": 6.0,
                 "policies": {"oracle_delays_ms": [0, 200]}},
    "profile": {"windows": 100, "baselines": False},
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


def run_checked(cmd: list[str], cwd: Path, env: dict) -> str:
    """Run a command; its stdout + stderr, or a failed assertion showing their tail."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{out[-6000:]}"
    return out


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
        return PipelineRepo(dst, {**self.env, "PYTHONPATH": str(dst)}, self.first_repro)


def _nan_flight(project: Path) -> None:
    """A flight CSV with NaNs in the user's raw folder, with its labels row."""
    import numpy as np
    import pandas as pd

    t = np.arange(200) / 50.0
    df = pd.DataFrame({"t": t, **{c: np.zeros(200) for c in ["roll_rate", "pitch_rate", "yaw_rate", "roll_rate_sp",
                                                            "pitch_rate_sp", "yaw_rate_sp"]}})
    df.loc[50:60, "pitch_rate"] = np.nan
    df.to_csv(project / "data/raw/real/bad_nan.csv", index=False)
    with open(project / "data/raw/real/labels.csv", "a") as f:
        f.write("bad_nan.csv,0,,\n")


@pytest.fixture(scope="session")
def pipeline_repo(tmp_path_factory) -> PipelineRepo:
    """The project's files (not tests/) in a fresh git repo with tiny params, a NaN flight added
    to data/raw/real/ (to be quarantined), after one `dvc repro`. Its MLflow store is the default
    sqlite one, <repo>/mlflow.db."""
    import yaml

    dst = tmp_path_factory.mktemp("e2e") / "hexfdi"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file() and (not f.startswith("tests/") or f.startswith("tests/data/")):  # real logs: generalize
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    params = merged(yaml.safe_load((dst / "params.yaml").read_text()), TINY)
    # three of the ood sets are enough here (a merge cannot drop keys, so they are picked)
    params["generalize"]["sets"] = {k: params["generalize"]["sets"][k] for k in ("heavy", "slow_motors", "noisy_gyro")}
    (dst / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = lambda *a: subprocess.run(["git", *a], cwd=dst, check=True, capture_output=True)
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "tiny copy")

    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_TRACKING", "DVC_"))}
    env.update(PATH=f"{BIN}{os.pathsep}{env.get('PATH', '')}", DVC_NO_ANALYTICS="1",
               MLFLOW_DISABLE_TELEMETRY="true", PYTHONPATH=str(dst))
    _nan_flight(dst)
    return PipelineRepo(dst, env, run_checked(["dvc", "repro"], dst, env))
