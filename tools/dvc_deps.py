"""dvc.yaml's code deps, made from the import graph: each stage lists exactly the project's source
files its script runs (the modules it imports, directly or through others, function-level imports
included; the packages whose ``__init__.py`` runs code), so an edit to any of them reruns the stage
and an edit to any other file reruns nothing.

    python tools/dvc_deps.py           # rewrite the code deps of every stage in dvc.yaml
    python tools/dvc_deps.py --check   # exit 1 and name each stage whose code deps are not these

The graph is grimp's (the one import-linter checks the layers on, ``pyproject.toml``). A stage's
other deps (data, models, reports, test logs) are kept as written, before its code deps.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "hexfdi_runtime", "hexfdi_monitor")   # the project's own packages
CODE_RE = re.compile(r"^(pipeline|hexfdi_runtime|hexfdi_monitor)(/|$)")
CMD_RE = re.compile(r"^python -m (pipeline\.stages\.\w+)$")


@lru_cache(maxsize=1)
def _graph():
    import grimp

    sys.path.insert(0, str(ROOT))
    try:
        return grimp.build_graph(*PACKAGES, cache_dir=None, exclude_type_checking_imports=True)
    finally:
        sys.path.remove(str(ROOT))


def module_file(name: str) -> Path:
    """The source file of one of the project's modules."""
    base = ROOT.joinpath(*name.split("."))
    return base / "__init__.py" if (base / "__init__.py").is_file() else base.with_suffix(".py")


def runs_code(path: Path) -> bool:
    """False for a package ``__init__.py`` that holds only a docstring (importing it runs nothing)."""
    body = ast.parse(path.read_text()).body
    return not all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def closure(module: str) -> set[str]:
    """``module`` and every module of the project it imports, transitively, with the parent
    packages of each (importing ``a.b.c`` runs ``a`` and ``a.b`` first, and what they import)."""
    g = _graph()
    seen: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += sorted(g.find_modules_directly_imported_by(m) - seen)
    return seen


def code_deps(module: str) -> list[str]:
    """The repository-relative source files a stage module runs, sorted."""
    files = {module_file(m) for m in closure(module)}
    return sorted(f.relative_to(ROOT).as_posix() for f in files if f.name != "__init__.py" or runs_code(f))


def stage_modules(text: str) -> dict[str, str]:
    """Stage name -> the stage module its ``cmd`` runs (every stage runs one)."""
    import yaml

    out = {}
    for name, stage in yaml.safe_load(text)["stages"].items():
        m = CMD_RE.match(stage["cmd"])
        if not m:
            raise SystemExit(f"dvc.yaml stage {name!r}: cmd {stage['cmd']!r} is not `python -m pipeline.stages.<name>`")
        out[name] = m.group(1)
    return out


def rewrite(text: str) -> str:
    """dvc.yaml's text with each stage's code deps replaced by :func:`code_deps` of its module."""
    modules = stage_modules(text)
    lines = text.splitlines(keepends=True)
    out: list[str] = []
    stage = None
    i = 0
    while i < len(lines):
        line = lines[i]
        m = re.match(r"^  (\w+):\s*$", line)
        if m:
            stage = m.group(1)
        if stage in modules and re.match(r"^    deps:\s*$", line):
            out.append(line)
            i += 1
            kept = []
            while i < len(lines) and re.match(r"^      - ", lines[i]):
                entry = lines[i].strip()[2:].split("#")[0].strip()
                if not CODE_RE.match(entry):
                    kept.append(lines[i])
                i += 1
            out += kept + [f"      - {f}\n" for f in code_deps(modules[stage])]
            continue
        out.append(line)
        i += 1
    return "".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="only check; exit 1 naming the stages that differ")
    args = p.parse_args(argv)
    path = ROOT / "dvc.yaml"
    text = path.read_text()
    new = rewrite(text)
    if args.check:
        if new == text:
            return 0
        import yaml

        old_s, new_s = yaml.safe_load(text)["stages"], yaml.safe_load(new)["stages"]
        for name in new_s:
            a, b = set(map(str, old_s[name].get("deps", []))), set(map(str, new_s[name].get("deps", [])))
            if a != b:
                print(f"dvc.yaml stage {name!r}: code deps missing {sorted(b - a)}, not run {sorted(a - b)}")
        print("run `python tools/dvc_deps.py` to rewrite them")
        return 1
    if new != text:
        path.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
