"""The tiny-params pipeline repo the end-to-end tests share: the project's files (not tests/, but
its real logs in tests/data/) in a fresh git repo with :data:`TINY` params, a NaN flight added to
data/raw/real/ (to be quarantined), after one `dvc repro`. Built once per test run
(:mod:`shared_build`), in the background from the run's start:

    python tests/pipeline_build.py FOLDER    # FOLDER/hexfdi, FOLDER/first_repro.txt
"""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

TINY = {
    "parallel": {"n_jobs": 1},     # the other xdist worker has the second core (tests/test_parallel.py: the pools)
    "simulate": {"flights_per_motor": 2, "healthy_flights": 3,
                 "mission": {"onset_s": [1.0, 2.0], "post_fault_s": 1.5, "altitude_m": [2.0, 3.0]}},
    "pretrain": {"hidden_size": 8, "max_epochs": 1, "batch_size": 64, "threads": 1},
    "fit": {"n_estimators": 5, "n_jobs": 1},
    "generalize": {"flights": 4, "in_distribution_flights": 4},
    "soak": {"hours": 0.01, "flight_s": [15.0, 25.0]},
    "recovery": {"flights_per_scenario": 1, "healthy_flights": 1, "healthy_flight_s": [3.0, 4.0], "post_fault_s": 3.0,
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
OOD_SETS = ("heavy", "slow_motors", "noisy_gyro")   # three of the ood sets are enough here
RECOVERY_SCENARIOS = ("hexa_hover_stop", "hexa_cruise8_stop", "quad_hover_partial")   # a hexa stop, cruise, a quad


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


def repo_env(repo: Path) -> dict:
    """For subprocesses in ``repo``: the venv first on PATH, the repo's own ``pipeline`` package, no
    MLFLOW_TRACKING* / DVC_* of the caller's."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_TRACKING", "DVC_"))}
    env.update(PATH=f"{BIN}{os.pathsep}{env.get('PATH', '')}", DVC_NO_ANALYTICS="1",
               MLFLOW_DISABLE_TELEMETRY="true", PYTHONPATH=str(repo))
    return env


def run_checked(cmd: list[str], cwd: Path, env: dict) -> str:
    """Run a command; its stdout + stderr, or a failed assertion showing their tail."""
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{out[-6000:]}"
    return out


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


def build(folder: Path) -> None:
    """The repo at ``folder/hexfdi`` after its first `dvc repro`, whose output is ``first_repro.txt``."""
    import yaml

    dst = folder / "hexfdi"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file() and (not f.startswith("tests/") or f.startswith("tests/data/")):  # real logs: generalize
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    params = merged(yaml.safe_load((dst / "params.yaml").read_text()), TINY)
    params["generalize"]["sets"] = {k: params["generalize"]["sets"][k] for k in OOD_SETS}  # a merge cannot drop keys
    params["recovery"]["scenarios"] = {k: params["recovery"]["scenarios"][k] for k in RECOVERY_SCENARIOS}
    (dst / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = lambda *a: subprocess.run(["git", *a], cwd=dst, check=True, capture_output=True)
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "tiny copy")
    _nan_flight(dst)
    (folder / "first_repro.txt").write_text(run_checked(["dvc", "repro"], dst, repo_env(dst)))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    from shared_build import main_build

    sys.exit(main_build(build))
