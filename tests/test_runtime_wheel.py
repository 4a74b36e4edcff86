"""The vehicle's wheel (``make wheel``): built, installed into a fresh venv that has numpy and
nothing else, its ``hexfdi-runtime`` command scores CSV flights as the runtime does in-process
and prints the latency table, and torch, scikit-learn, pandas, pyarrow and the pipeline stay
unimportable there; with its ``[monitor]`` extra in another fresh venv, ``hexfdi-monitor`` names a
stopped motor of the simulated autopilot."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import CALM, QUICK_SIM, ROOT, free_udp_port, merged
from test_runtime import HEALTHY, M3, P, toy_arrays

from hexfdi_runtime import Detector, __version__
from pipeline.models.export import write_npz
from pipeline.sim.dataset import simulate_dataset, write_dataset
from pipeline.sources.table import SIGNALS

pytestmark = pytest.mark.slow


def run(cmd: list, timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)


def no_index(reason: str) -> None:
    """No package index: a skip on a developer's machine, a failure in CI (the ``CI`` variable set,
    as GitHub Actions, GitLab CI and most runners set it)."""
    if os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no"):
        pytest.fail(f"CI is set, so this may not skip: {reason}")
    pytest.skip(reason)


def _venv(root: Path, *packages) -> tuple[Path, dict]:
    """A fresh venv (no system site packages) at root/venv holding numpy (this interpreter's
    version) and ``packages``; (its python, the environment to run it in). Skips without a
    package index on a developer's machine; fails in CI (``CI`` set), where a missing index is a
    broken environment."""
    made = run([sys.executable, "-m", "venv", root / "venv"], timeout=180)
    assert made.returncode == 0, made.stderr
    # nothing from this interpreter's environment may leak into the venv's processes
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    py = root / "venv" / "bin" / "python"
    pip = [py, "-m", "pip", "--disable-pip-version-check", "--quiet"]
    numpy = run([*pip, "install", f"numpy=={np.__version__}"], timeout=600, env=env, cwd=root)
    if numpy.returncode != 0:
        no_index(f"numpy=={np.__version__} could not be installed into a fresh venv (no package index?): "
                 f"{numpy.stderr[-500:]}")
    t0 = time.perf_counter()
    installed = run([*pip, "install", *packages], timeout=600, env=env, cwd=root)
    print(f"{[Path(str(p)).name for p in packages]} installed in {time.perf_counter() - t0:.1f} s")
    if installed.returncode != 0 and ("No matching distribution" in installed.stderr
                                      or "Could not find a version" in installed.stderr):
        no_index(f"{packages} could not be installed into a fresh venv (no package index?): "
                 f"{installed.stderr[-500:]}")
    assert installed.returncode == 0, installed.stdout + installed.stderr
    return py, env


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    built = run([sys.executable, ROOT / "tools" / "build_runtime_wheel.py", "--out",
                 tmp_path_factory.mktemp("wheel") / "dist"], timeout=300)
    assert built.returncode == 0, built.stdout + built.stderr
    path = Path(built.stdout.strip().splitlines()[-1])
    assert path.name == f"hexfdi_runtime-{__version__}-py3-none-any.whl" and path.is_file()
    return path


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory, wheel):
    """The built wheel in a fresh venv holding numpy and the wheel."""
    root = tmp_path_factory.mktemp("vehicle")
    py, env = _venv(root, wheel)
    print(f"wheel {wheel.stat().st_size} bytes")
    return {"root": root, "wheel": wheel, "py": py, "command": py.parent / "hexfdi-runtime", "env": env}


@pytest.fixture(scope="module")
def vehicle_with_monitor(tmp_path_factory, wheel):
    """The wheel with its [monitor] extra (pymavlink at the lock's versions) in another fresh venv."""
    lock = {line.split("==")[0].lower(): line.strip() for line in (ROOT / "requirements.lock").read_text().splitlines()
            if "==" in line}
    root = tmp_path_factory.mktemp("vehicle-monitor")
    py, env = _venv(root, *[lock[name] for name in ("pymavlink", "lxml", "fastcrc")], f"{wheel}[monitor]")
    return {"root": root, "py": py, "env": env}


def test_the_wheel_holds_the_runtime_and_the_monitor_with_numpy_its_only_dependency(vehicle):
    with zipfile.ZipFile(vehicle["wheel"]) as z:
        names = z.namelist()
        meta = z.read(f"hexfdi_runtime-{__version__}.dist-info/METADATA").decode()
        entry = z.read(f"hexfdi_runtime-{__version__}.dist-info/entry_points.txt").decode()
    assert {n.split("/")[0] for n in names} == {"hexfdi_runtime", "hexfdi_monitor",
                                                 f"hexfdi_runtime-{__version__}.dist-info"}
    for package in ("hexfdi_runtime", "hexfdi_monitor"):
        assert {Path(n).name for n in names if n.startswith(f"{package}/")} == \
            {p.name for p in (ROOT / package).glob("*.py")}
    requires = [line for line in meta.splitlines() if line.startswith("Requires-Dist:")]
    assert requires == ["Requires-Dist: numpy>=2.0", 'Requires-Dist: pymavlink>=2.4.40; extra == "monitor"']
    assert "hexfdi-runtime = hexfdi_runtime.cli:main" in entry and "hexfdi-monitor = hexfdi_monitor.command:main" in entry


def test_without_the_monitor_extra_the_monitor_says_how_to_install_it(vehicle):
    monitor = vehicle["py"].parent / "hexfdi-monitor"
    r = run([monitor, "--model", vehicle["root"] / "none.npz"], timeout=120, env=vehicle["env"], cwd=vehicle["root"])
    assert r.returncode == 1 and "none.npz" in r.stderr               # the detector file is checked first
    write_npz(vehicle["root"] / "toy.npz", toy_arrays())
    r = run([monitor, "--model", vehicle["root"] / "toy.npz", "--duration", "0.1"], timeout=120, env=vehicle["env"],
            cwd=vehicle["root"])
    assert r.returncode == 1 and "[monitor]" in r.stderr and "pymavlink" in r.stderr, r.stderr
    # one command per job: the runtime's command has no monitor of its own
    r = run([vehicle["command"], "monitor", "--model", vehicle["root"] / "toy.npz"], timeout=120, env=vehicle["env"],
            cwd=vehicle["root"])
    assert r.returncode == 2 and "invalid choice: 'monitor'" in r.stderr, r.stderr


def test_only_numpy_and_the_runtime_are_importable_in_the_venv(vehicle):
    probe = ("import importlib, json\n"
             "out = {}\n"
             "for m in ('torch', 'sklearn', 'pandas', 'pyarrow', 'pipeline', 'numpy', 'hexfdi_runtime'):\n"
             "    try:\n"
             "        out[m] = importlib.import_module(m).__file__\n"
             "    except ImportError:\n"
             "        out[m] = None\n"
             "print(json.dumps(out))\n")
    r = run([vehicle["py"], "-c", probe], timeout=120, env=vehicle["env"], cwd=vehicle["root"])
    assert r.returncode == 0, r.stderr
    found = json.loads(r.stdout)
    assert {m: found[m] for m in ("torch", "sklearn", "pandas", "pyarrow", "pipeline")} == dict.fromkeys(
        ("torch", "sklearn", "pandas", "pyarrow", "pipeline"))
    venv = str(vehicle["py"].parent.parent)
    assert found["numpy"].startswith(venv) and found["hexfdi_runtime"].startswith(venv), found


def test_the_command_scores_csv_flights_as_the_runtime_does(vehicle):
    """A toy detector (with a flight context) on a flight whose motor 3 fails at sample 100, a
    healthy one, a simulated flight and a file that is not a flight: the installed command gives
    the verdicts of Detector.scan_arrays in this interpreter, and names the bad file."""
    root = vehicle["root"]
    arrays = {**toy_arrays(alarm_k=3), "context_error_tau_s": np.array([0.5]), "context_noise_tau_s": np.array([1.0])}
    model = root / "detector.npz"
    write_npz(model, arrays)
    flights = root / "flights"
    flights.mkdir()
    t = np.arange(200) * 0.02
    for name, rows in (("fault.csv", [HEALTHY] * 100 + [M3] * 100), ("healthy.csv", [HEALTHY] * 200)):
        pd.DataFrame({"t": t, **dict(zip(SIGNALS, np.array(rows).T))}).to_csv(flights / name, index=False)
    sim = write_dataset(simulate_dataset(merged(QUICK_SIM, CALM), flights=1, seed=3, fault_motor=2, progress=False),
                        root / "sim")
    sim_csv = root / "sim" / sim["file"].iloc[0]
    (flights / "bad.csv").write_text("t,roll_rate\n0,1\n")
    paths = [flights / "fault.csv", flights / "healthy.csv", sim_csv, flights / "bad.csv"]

    r = run([vehicle["command"], "score", "--model", model, *paths], timeout=300, env=vehicle["env"], cwd=root)
    assert r.returncode == 0, r.stderr
    assert "scored 3 of 4 flights" in r.stderr and "bad.csv" in r.stderr
    report = json.loads(r.stdout)
    by = {Path(f["file"]).name: f for f in report["flights"]}
    assert report["n_motors"] == 6 and report["alarm_rule"]["k"] == 3
    assert by["fault.csv"]["verdict"] == "motor 3" and by["fault.csv"]["alarm_t_s"] == pytest.approx(t[102])
    assert by["healthy.csv"]["verdict"] == "healthy" and by["healthy.csv"]["alarm_t_s"] is None
    assert by["bad.csv"]["status"] == "error" and "missing columns" in by["bad.csv"]["error"]
    det = Detector.load(model)
    for path in paths[:3]:
        df = pd.read_csv(path)
        scan = det.scan_arrays(df[SIGNALS].to_numpy(np.float64), exact_probability=False)
        got = by[path.name]
        assert got["status"] == "scored" and got["windows"] == len(df) - P
        assert got["alarm_motor"] == scan.alarm_motor
        if scan.alarm:
            assert got["alarm_t_s"] == df["t"].iloc[scan.alarm_step]
            assert got["alarm_probability"] == scan.probability[scan.alarm_step - P]


def test_the_command_prints_the_latency_table(vehicle):
    model = vehicle["root"] / "profiled.npz"
    write_npz(model, toy_arrays())
    r = run([vehicle["command"], "profile", "--model", model, "--windows", "200", "--batch", "100"], timeout=300,
            env=vehicle["env"], cwd=vehicle["root"])
    assert r.returncode == 0, r.stderr
    assert "streaming update, us/window" in r.stdout and "batch of 100:" in r.stdout and "windows/s" in r.stdout
    missing = run([vehicle["command"], "profile", "--model", vehicle["root"] / "nowhere.npz"], timeout=120,
                  env=vehicle["env"], cwd=vehicle["root"])
    assert missing.returncode == 1 and "nowhere.npz" in missing.stderr


class Lines:
    """A process's stdout read line by line in a thread: a test can wait (bounded) for a line and
    still have all of it at the end."""

    def __init__(self, proc: subprocess.Popen):
        self.proc, self.lines, self.new = proc, [], threading.Condition()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self.new:
                self.lines.append(line)
                self.new.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """True once a line holds ``text``; False after ``timeout_s`` or when the process has ended without it."""
        deadline = time.monotonic() + timeout_s
        with self.new:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self.thread.is_alive()):
                    return False
                self.new.wait(min(left, 0.5))
            return True

    def text(self) -> str:
        self.thread.join(60)
        with self.new:
            return "".join(self.lines)


def test_with_the_monitor_extra_the_vehicle_monitors_a_simulated_autopilot(vehicle_with_monitor, tmp_path):
    """The wheel's [monitor] extra (pymavlink, at the lock's versions) in the numpy-only venv: its
    ``hexfdi-monitor`` names a stopped motor of the simulated autopilot (this interpreter, UDP on
    127.0.0.1) with the default detector, and pandas, torch and the pipeline are still absent."""
    from pipeline.autopilot import Autopilot, AutopilotConfig, SimFlight

    vehicle = vehicle_with_monitor
    port = free_udp_port()
    ap = Autopilot(AutopilotConfig(connect=f"udpout:127.0.0.1:{port}", speed=2.0,
                                   flight=SimFlight(mission="hover", seed=3, fault_motor=4, onset_s=6.0, duration_s=8.0)))
    ap.prepare()
    log = tmp_path / "vehicle.csv"
    connect = f"udpin:127.0.0.1:{port}"
    monitor = subprocess.Popen([str(vehicle["py"].parent / "hexfdi-monitor"), "--connect", connect,
                                "--model", str(ROOT / "tests" / "data" / "monitor" / "detector.npz"), "--clock-speed",
                                "2", "--log", str(log), "--summary", str(tmp_path / "summary.json")],
                               env=vehicle["env"], cwd=vehicle["root"], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    output = Lines(monitor)
    try:
        # the autopilot starts once the monitor's port is bound (its link_open event), not before
        assert output.wait_for(f"info: opened {connect}", 60), output.text()
        ap.start()
        assert ap.finished.wait(120)
    finally:
        monitor.terminate()
        monitor.wait(60)
    out = output.text()
    assert monitor.returncode == 0, out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [a["motor"] for a in summary["alarms"]] == [4], out
    probe = run([vehicle["py"], "-c", "import importlib.util as u; print([m for m in ('pandas', 'torch', 'pipeline', "
                 "'pymavlink') if u.find_spec(m)])"], timeout=60, env=vehicle["env"], cwd=vehicle["root"])
    assert probe.stdout.strip() == "['pymavlink']"


def test_without_a_package_index_ci_fails_where_a_developer_skips(monkeypatch):
    for value in ("", "0", "false"):
        monkeypatch.setenv("CI", value)
        with pytest.raises(pytest.skip.Exception, match="no index here"):
            no_index("no index here")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception):
        no_index("no index here")
    for value in ("true", "1"):
        monkeypatch.setenv("CI", value)
        with pytest.raises(pytest.fail.Exception, match="CI is set, so this may not skip: no index here"):
            no_index("no index here")
