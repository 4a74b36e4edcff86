"""dvc.yaml's hand-written deps against the code: each stage must declare every module of
``pipeline/`` and ``hexfdi_runtime/`` that its script imports (directly or through other modules,
lazy imports inside functions included) and every repository path its script names, so that
editing any of them reruns the stage. And the opposite: files Python generates (bytecode) must never count as deps.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "hexfdi_runtime")   # the project's own packages
# repository paths a stage script may name: inputs and outputs of the pipeline
PATH_RE = re.compile(r"^(data|reports|models|tests/data)/[\w./-]+$")


def module_file(name: str) -> Path | None:
    """The source file of a module of the project's packages (None: not ours, or no such module)."""
    if name.split(".")[0] not in PACKAGES:
        return None
    base = ROOT.joinpath(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def imported_modules(path: Path, name: str) -> set[str]:
    """The project's modules a module imports anywhere in its body (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)   # `from pipeline import sim` names a module
    return {m for m in out if module_file(m) is not None}


def closure(name: str) -> set[str]:
    """``name`` and every module of the project it imports, transitively, with their parent packages."""
    seen: set[str] = set()
    todo = [name]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]          # importing a.b.c runs a and a.b
        todo += sorted(imported_modules(module_file(m), m) - seen)
    return seen


def is_docstring_only(path: Path) -> bool:
    body = ast.parse(path.read_text()).body
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def code_files(module: str) -> set[str]:
    """Repository-relative source files a stage module depends on. Package ``__init__.py`` files
    that hold only a docstring run no code and are left out."""
    files = set()
    for m in closure(module):
        f = module_file(m)
        if f.name == "__init__.py" and is_docstring_only(f):
            continue
        files.add(f.relative_to(ROOT).as_posix())
    return files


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
CMD_RE = re.compile(r"^python -m (pipeline\.stages\.\w+)$")


def test_every_stage_runs_a_stage_module():
    for name, stage in STAGES.items():
        m = CMD_RE.match(stage["cmd"])
        assert m and module_file(m.group(1)) is not None, f"{name}: {stage['cmd']!r}"


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_deps_cover_its_imports_and_paths(name):
    stage = STAGES[name]
    module = CMD_RE.match(stage["cmd"]).group(1)
    deps = declared(stage, "deps")
    missing = sorted(f for f in code_files(module) if not covered(f, deps))
    assert not missing, f"dvc.yaml stage {name!r} runs code it does not list in deps: {missing}"
    io = deps | declared(stage, "outs", "metrics", "plots")
    unnamed = sorted(p for p in named_paths(module_file(module)) if not covered(p, io))
    assert not unnamed, f"dvc.yaml stage {name!r}: its script names paths that are neither deps nor outs: {unnamed}"


def test_the_closure_sees_lazy_and_transitive_imports(tmp_path):
    """The checker itself: a function-level import and a module imported through another count."""
    fit = code_files("pipeline.stages.fit")
    assert "pipeline/io.py" in fit and "pipeline/params.py" in fit and "pipeline/models/hybrid.py" in fit
    assert "pipeline/errors.py" in fit          # run_stage imports it inside the function
    assert "pipeline/models/lstm.py" in fit     # through pipeline.models.hybrid
    assert "hexfdi_runtime/lstm.py" in code_files("pipeline.stages.profile")   # the runtime's relative imports
    assert not covered("pipeline/io.py", {"pipeline/stages/fit.py"}) and covered("pipeline/sim/x.py", {"pipeline/sim"})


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
