"""Build the vehicle's wheel: ``dist/hexfdi_runtime-<version>-py3-none-any.whl`` (``make wheel``).

The wheel holds the ``hexfdi_runtime`` package and the live monitor ``hexfdi_monitor`` (no
``pipeline``), depends on numpy only (the monitor's pymavlink is the ``[monitor]`` extra) and
installs the ``hexfdi-runtime`` and ``hexfdi-monitor`` commands. The packages are copied with
``tools/runtime-wheel/pyproject.toml`` into a temporary folder and built there by
``pip wheel --no-deps --no-build-isolation`` with this interpreter's setuptools, so nothing is
downloaded and the working tree gets no build leftovers. The version is
``hexfdi_runtime.__version__``. Prints the wheel's path; exit 1 when the build fails or the wheel
holds anything but the packages and their metadata. Beside the wheel it writes ``monitor.json``:
params.yaml's ``monitor`` block (checked), the settings file of ``hexfdi-monitor --settings`` on the
vehicle, which has no YAML reader.

    python tools/build_runtime_wheel.py [--out dist]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "hexfdi_runtime"
PACKAGES = (PACKAGE, "hexfdi_monitor")
PROJECT = ROOT / "tools" / "runtime-wheel"
BUILD_TIMEOUT_S = 300


def build(out: Path) -> Path:
    """Build the wheel into ``out``; returns its path. RuntimeError when pip fails or the wheel
    holds more than the packages."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hexfdi-runtime-wheel-") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        for name in ("pyproject.toml", "README.md"):
            shutil.copy2(PROJECT / name, src / name)
        for package in PACKAGES:
            shutil.copytree(ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__", "*.py[cod]"))
        wheels = Path(tmp) / "wheels"
        cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
               "--wheel-dir", str(wheels), str(src)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
        built = sorted(wheels.glob("hexfdi_runtime-*-py3-none-any.whl"))
        if r.returncode != 0 or len(built) != 1:
            raise RuntimeError(f"pip wheel failed (exit {r.returncode}):\n{r.stdout}{r.stderr}")
        with zipfile.ZipFile(built[0]) as z:
            tops = {n.split("/")[0] for n in z.namelist()}
        extra = sorted(t for t in tops if t not in PACKAGES and not t.endswith(".dist-info"))
        if extra:
            raise RuntimeError(f"{built[0].name} holds more than {list(PACKAGES)}: {extra}")
        dest = out / built[0].name
        shutil.copy2(built[0], dest)
    return dest


def write_monitor_settings(path: Path) -> Path:
    """params.yaml's ``monitor`` block, checked, as JSON at ``path`` (ValueError naming a bad key)."""
    sys.path.insert(0, str(ROOT))
    from hexfdi_monitor.settings import check_settings
    from pipeline.common.params import block, load_params

    settings = check_settings(block(load_params(ROOT / "params.yaml"), "monitor"))
    path.write_text(json.dumps({"monitor": settings}, indent=2, sort_keys=True) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "dist"), help="folder for the wheel (default: dist/)")
    args = p.parse_args(argv)
    try:
        wheel = build(Path(args.out))
        write_monitor_settings(Path(args.out) / "monitor.json")
        print(wheel)
    except (RuntimeError, subprocess.TimeoutExpired, ValueError) as exc:
        print(f"build_runtime_wheel: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
