"""Reading params.yaml: the one place every knob lives."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import ParamError

PARAMS_FILE = "params.yaml"


def repo_root(start: str | os.PathLike | None = None) -> Path:
    """The project root: the nearest folder upwards from ``start`` (default: the current folder,
    where DVC runs a stage) holding params.yaml; else $DVC_ROOT when DVC runs the stage; else the
    current folder. The current folder comes first: ``dvc exp run --temp`` / ``--queue`` runs the
    stages in a copy under ``<repo>/.dvc/tmp/exps/`` with its own params.yaml (the experiment's)
    while $DVC_ROOT still names the workspace, whose params are not the experiment's."""
    here = Path(start or os.getcwd()).resolve()
    for d in (here, *here.parents):
        if (d / PARAMS_FILE).exists():
            return d
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    return here


def load_params(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Load params.yaml (default: the one at the repo root); {} when there is none."""
    p = Path(path) if path else repo_root() / PARAMS_FILE
    if not p.exists():
        if path:
            raise ParamError(str(p), "params file not found")
        return {}
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ParamError(str(p), f"not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ParamError(str(p), "must hold a mapping of stage blocks")
    return data


def block(params: dict[str, Any], name: str) -> dict[str, Any]:
    """One stage's block of params (a copy); {} when absent."""
    b = params.get(name) or {}
    if not isinstance(b, dict):
        raise ParamError(name, f"must be a mapping, got {type(b).__name__}")
    return dict(b)


def build(cls, settings: dict[str, Any], name: str, **fixed: Any):
    """``cls(**settings, **fixed)`` with the block's keys checked against the constructor: an
    unknown key is a :class:`ParamError` naming ``<name>.<key>`` and the known keys, not a
    TypeError from deep inside. Estimators store their parameters as given and check them in
    ``fit``; one with a ``check_params()`` method is checked here too, so that a bad value is a
    ParamError naming its key before any work starts."""
    import inspect

    sig = inspect.signature(cls.__init__)
    known = [k for k in sig.parameters if k not in ("self", *fixed)]
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise ParamError(f"{name}.{unknown[0]}", f"unknown setting (known: {known})")
    try:
        obj = cls(**settings, **fixed)
        check = getattr(obj, "check_params", None)
        if callable(check):
            check()
        return obj
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ParamError):
            raise
        raise ParamError(name, str(exc)) from exc


def check_keys(settings: dict[str, Any], known: list[str], name: str) -> dict[str, Any]:
    """The block itself, after checking that it holds only ``known`` keys."""
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise ParamError(f"{name}.{unknown[0]}", f"unknown setting (known: {sorted(known)})")
    return settings
