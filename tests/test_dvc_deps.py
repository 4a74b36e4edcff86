"""dvc.yaml's deps against the code: each stage's code deps are exactly what
``tools/dvc_deps.py`` makes from the import graph (every module of the project its script runs,
directly or through other modules, function-level imports included, and nothing else), and every
repository path its script names is a dep or an out, so that editing any of them reruns the
stage. And the opposite: files Python generates (bytecode) must never count as deps; an edit to
the runtime or the closed loop leaves the simulated data up to date.
"""

from __future__ import annotations

import ast
import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
# repository paths a stage script may name: inputs and outputs of the pipeline
PATH_RE = re.compile(r"^(data|reports|models|tests/data)/[\w./-]+$")
_spec = importlib.util.spec_from_file_location("dvc_deps", ROOT / "tools/dvc_deps.py")
dvc_deps = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dvc_deps)


def named_paths(path: Path) -> set[str]:
    """The repository paths (``data/...``, ``reports/...``, ``models/...``) a module's code names."""
    tree = ast.parse(path.read_text())
    return {n.value.rstrip("/") for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and PATH_RE.match(n.value)}


def declared(stage: dict, *sections: str) -> set[str]:
    out = set()
    for sec in sections:
        for entry in stage.get(sec, []) or []:
            out.add(next(iter(entry)) if isinstance(entry, dict) else entry)
    return {e.rstrip("/") for e in out}


def covered(path: str, decl: set[str]) -> bool:
    return any(path == d or path.startswith(d + "/") for d in decl)


STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
CMD_RE = dvc_deps.CMD_RE


def test_every_stage_runs_a_stage_module():
    for name, stage in STAGES.items():
        m = CMD_RE.match(stage["cmd"])
        assert m and dvc_deps.module_file(m.group(1)).is_file(), f"{name}: {stage['cmd']!r}"


def test_code_deps_are_the_import_graphs():
    text = (ROOT / "dvc.yaml").read_text()
    assert dvc_deps.rewrite(text) == text, "dvc.yaml's code deps are not the import graph's: " \
                                            "run `python tools/dvc_deps.py` (--check names the stages)"


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_script_paths_are_deps_or_outs(name):
    stage = STAGES[name]
    module = CMD_RE.match(stage["cmd"]).group(1)
    io = declared(stage, "deps", "outs", "metrics", "plots")
    unnamed = sorted(p for p in named_paths(dvc_deps.module_file(module)) if not covered(p, io))
    assert not unnamed, f"dvc.yaml stage {name!r}: its script names paths that are neither deps nor outs: {unnamed}"


def test_the_closure_sees_lazy_and_transitive_imports():
    """The generator itself: a function-level import and a module imported through another count;
    docstring-only package files and modules the stage never imports do not."""
    fit = dvc_deps.code_deps("pipeline.stages.fit")
    assert "pipeline/common/io.py" in fit and "pipeline/common/params.py" in fit and "pipeline/models/hybrid.py" in fit
    assert "pipeline/common/errors.py" in fit          # run_stage imports it inside the function
    assert "pipeline/models/lstm.py" in fit     # through pipeline.models.hybrid
    assert "pipeline/models/__init__.py" not in fit and "pipeline/__init__.py" in fit   # docstring only / __version__
    assert "hexfdi_runtime/lstm.py" in dvc_deps.code_deps("pipeline.stages.profile")   # the runtime's relative imports
    for stage in ("simulate", "simulate_tests", "simulate_soak"):       # the simulated data: no detector code
        deps = dvc_deps.code_deps(f"pipeline.stages.{stage}")
        assert not [f for f in deps if f.startswith(("hexfdi_runtime", "pipeline/closedloop", "pipeline/models"))], deps
    for stage in ("soak", "generalize", "profile"):      # they unpickle the saved baselines: their code counts
        assert "pipeline/models/baselines/svm.py" in dvc_deps.code_deps(f"pipeline.stages.{stage}"), stage
    sim = dvc_deps.code_deps("pipeline.stages.simulate")
    assert "pipeline/sim/flyability_study.py" not in sim     # a module of the folder the stage never imports
    assert not covered("pipeline/common/io.py", {"pipeline/stages/fit.py"}) and covered("pipeline/sim/x.py", {"pipeline/sim"})


@pytest.mark.slow
def test_bytecode_leaves_dvc_status_clean(pipeline_repo, tmp_path):
    """Python writing bytecode into the dep folders (what any import does on an ordinary machine)
    changes nothing DVC hashes: `dvc status` stays clean; a real source edit is seen."""
    repo = pipeline_repo.copy(tmp_path / "repo")
    env = {k: v for k, v in repo.env.items() if k != "PYTHONDONTWRITEBYTECODE"}
    subprocess.run([sys.executable, "-m", "compileall", "-q", "pipeline", "tests/data"], cwd=repo.path, env=env,
                   check=True)
    subprocess.run([sys.executable, "-c", "import pipeline.sim.simulator, pipeline.sources.ulog"], cwd=repo.path,
                   env=env, check=True)
    assert list((repo.path / "pipeline/sim/__pycache__").glob("*.pyc"))
    (repo.path / "tests/data/ulog/.pytest_cache").mkdir()   # a tool's cache inside a data dep
    (repo.path / "tests/data/ulog/.pytest_cache/x").write_text("cache")
    status = subprocess.run([sys.executable, "-m", "dvc", "status"], cwd=repo.path, env=env, capture_output=True,
                            text=True)
    assert status.returncode == 0 and "up to date" in status.stdout, status.stdout + status.stderr
    with open(repo.path / "pipeline/sim/airframes.py", "a") as f:
        f.write("\n# an edit\n")
    status = subprocess.run([sys.executable, "-m", "dvc", "status"], cwd=repo.path, env=env, capture_output=True,
                            text=True)
    assert "changed deps" in status.stdout and "pipeline/sim" in status.stdout, status.stdout
    shutil.rmtree(repo.path / "tests/data/ulog/.pytest_cache")
    subprocess.run(["git", "checkout", "pipeline/sim/airframes.py"], cwd=repo.path, check=True)

    # an edit to the runtime or to the closed loop changes no simulated data: no simulate stage reruns
    for edited in ("hexfdi_runtime/detector.py", "pipeline/closedloop/study.py", "pipeline/closedloop/response.py"):
        with open(repo.path / edited, "a") as f:
            f.write("\n# an edit\n")
    status = subprocess.run([sys.executable, "-m", "dvc", "status"], cwd=repo.path, env=env, capture_output=True,
                            text=True).stdout
    stale = set(re.findall(r"^(\w+):", status, re.M))
    assert {"recovery", "export"} <= stale, status
    assert not stale & {"simulate", "simulate_tests", "simulate_soak"}, status
