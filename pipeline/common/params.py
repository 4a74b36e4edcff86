"""Reading params.yaml: the one place every knob lives."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Mapping

import yaml

from pipeline.common.errors import ParamError
from pipeline.common.grid import SAMPLE_RATE_HZ

PARAMS_FILE = "params.yaml"
# The knobs that set a flight table's grid: each must be the detector's sample rate.
GRID_RATE_KEYS = (("simulate", "timing", "log_hz"), ("ingest", "ulog", "sample_rate_hz"), ("validate", "sample_rate_hz"))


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


class ParamsLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's scalars, as DVC writes them: ``1e-05`` is a float
    (YAML 1.1 wants a decimal point, ``1.0e-5``) and only true / false are booleans (not yes, no,
    on, off). ``dvc exp run -S`` writes an experiment's params.yaml that way; with 1.1's rules
    a value would reach the stages as the string '1e-05' or the boolean True for 'yes'."""


ParamsLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
ParamsLoader.add_implicit_resolver("tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"),
                                   list("tTfF"))
ParamsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def load_params(path: str | os.PathLike | None = None, required: bool = True) -> dict[str, Any]:
    """Load params.yaml (default: the one at the repo root).

    A missing file is a :class:`ParamError` naming it and the working directory: the stages and
    the CLI read every knob from it and have no defaults of their own. ``required=False`` (for a
    caller that can do without, the default path only) gives {} when there is none."""
    p = Path(path) if path else repo_root() / PARAMS_FILE
    if not p.exists():
        if path or required:
            raise ParamError(str(p), f"params file not found (working directory {os.getcwd()}); every knob "
                                     "is read from it")
        return {}
    try:
        data = yaml.load(p.read_text(), Loader=ParamsLoader) or {}
    except yaml.YAMLError as exc:
        raise ParamError(str(p), f"not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ParamError(str(p), "must hold a mapping of stage blocks")
    check_grid_rates(data)
    return data


def check_grid_rates(params: Mapping[str, Any]) -> None:
    """Each grid-rate knob of ``params`` that is set (:data:`GRID_RATE_KEYS`) must equal
    :data:`pipeline.common.grid.SAMPLE_RATE_HZ`: the detector works on that grid, and a flight table on
    another one would be read as if it were on it. Else a :class:`ParamError` naming the knob."""
    for path in GRID_RATE_KEYS:
        node: Any = params
        for key in path:
            node = node.get(key) if isinstance(node, Mapping) else None
        if node is None:
            continue
        if isinstance(node, bool) or not isinstance(node, (int, float)) or float(node) != SAMPLE_RATE_HZ:
            raise ParamError(".".join(path), f"must be {SAMPLE_RATE_HZ:g} Hz, got {node!r}: the detector works on a "
                                             f"{SAMPLE_RATE_HZ:g} Hz grid (pipeline.common.grid.SAMPLE_RATE_HZ)")


def block(params: dict[str, Any], name: str) -> dict[str, Any]:
    """One stage's block of params (a copy); {} when absent."""
    b = params.get(name) or {}
    if not isinstance(b, dict):
        raise ParamError(name, f"must be a mapping, got {type(b).__name__}")
    return dict(b)


def require(settings: Mapping[str, Any], key: str, where: str) -> Any:
    """``settings[key]`` of the params block ``where`` (e.g. ``"window"`` or ``"ingest.ulog"``); a
    missing key is a :class:`ParamError` naming ``<where>.<key>`` (the value may be null)."""
    if not isinstance(settings, Mapping):
        raise ParamError(where, f"must be a mapping, got {type(settings).__name__}")
    if key not in settings:
        raise ParamError(f"{where}.{key}", f"missing from {PARAMS_FILE}")
    return settings[key]


def require_all(settings: Mapping[str, Any], keys, where: str) -> Mapping[str, Any]:
    """``settings`` itself, after :func:`require` of each of ``keys``: a stage hands a block to a
    library config whose own defaults it must not fall back on."""
    for key in keys:
        require(settings, key, where)
    return settings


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
