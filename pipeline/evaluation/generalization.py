"""Out-of-distribution (ood) test sets and the generalization report.

An ood set is the training simulator with one setting shifted beyond what training saw (a
heavier vehicle, slower motors, twice the gyro noise, strong gusts, softer rate gains, ...).
params.yaml ``generalize.sets`` names each set and its shift as ``scale`` (multiply) and / or
``set`` (replace) entries on dotted paths:

- ``airframe.<key>``: the training airframe's entry in ``airframes`` (e.g. ``airframe.mass_kg``);
- ``simulate.<section>.<key>``: the simulator block (e.g. ``simulate.sensors.gyro_noise_density``);
  list values are scaled element-wise.

:func:`resolve_set` applies a shift and returns the changed paths, so a test can check that a set
differs from training in what it claims and only in it. Scoring a model on the sets is
:mod:`pipeline.evaluation.generalization_scores` (this module only makes and stores them, so the stages that
simulate the sets do not depend on the metrics or the runtime).
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import numpy as np
import pandas as pd

from pipeline.common.errors import ParamError
from pipeline.common.params import require
from pipeline.sources.table import TABLE_COLUMNS, as_table


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _get_parent(root: dict, parts: list[str], path: str) -> dict:
    node = root
    for p in parts[:-1]:
        if not isinstance(node, dict) or p not in node:
            raise ParamError(path, "no such setting to shift")
        node = node[p]
    if not isinstance(node, dict) or parts[-1] not in node:
        raise ParamError(path, "no such setting to shift")
    return node


def _scaled(value: Any, factor: float, path: str) -> Any:
    if isinstance(value, bool) or value is None:
        raise ParamError(path, f"cannot scale {value!r}")
    if isinstance(value, (list, tuple)):
        return [_scaled(v, factor, path) for v in value]
    if not isinstance(value, (int, float)):
        raise ParamError(path, f"cannot scale {value!r}")
    return float(value) * float(factor)


def resolve_set(simulate: Mapping[str, Any], airframes: Mapping[str, Any], shift: Mapping[str, Any],
                name: str = "set") -> tuple[dict, dict, list[str]]:
    """The simulate block and airframes of one ood set: (simulate, airframes, changed paths).

    ``shift``: {"scale": {path: factor}, "set": {path: value}}; paths as in the module docstring.
    The changed paths are those whose value differs from training (sorted), in the same
    ``airframe.<key>`` / ``simulate.<...>`` form."""
    unknown = set(shift) - {"scale", "set", "flights", "note"}
    if unknown:
        raise ParamError(f"generalize.sets.{name}", f"unknown keys {sorted(unknown)}; use scale, set, note")
    sim, afs = copy.deepcopy(dict(simulate)), copy.deepcopy(dict(airframes))
    af_name = sim.get("airframe", "typhoon_h480")
    if af_name not in afs:
        raise ParamError("simulate.airframe", f"{af_name!r} is not in airframes")
    roots = {"airframe": afs[af_name], "simulate": sim}
    for op in ("scale", "set"):
        for path, value in (shift.get(op) or {}).items():
            parts = str(path).split(".")
            if parts[0] not in roots or len(parts) < 2:
                raise ParamError(f"generalize.sets.{name}.{op}.{path}",
                                 "a path starts with airframe. or simulate.")
            parent = _get_parent(roots[parts[0]], parts[1:], f"generalize.sets.{name}.{op}.{path}")
            key = parts[-1]
            parent[key] = _scaled(parent[key], value, f"generalize.sets.{name}.{op}.{path}") if op == "scale" \
                else copy.deepcopy(value)
    before = {**{f"airframe.{k}": v for k, v in _flatten(airframes[af_name]).items()},
              **{f"simulate.{k}": v for k, v in _flatten(simulate).items()}}
    after = {**{f"airframe.{k}": v for k, v in _flatten(afs[af_name]).items()},
             **{f"simulate.{k}": v for k, v in _flatten(sim).items()}}
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    return sim, afs, changed


def flights_table(results) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Simulated flights as the flight table and its metadata (airborne rows only: from lift-off)."""
    parts, meta = [], []
    for r in results:
        df = r.frame()
        if np.isfinite(r.liftoff_s):
            df = df[df["t"] >= r.liftoff_s - 1e-9]
        df.insert(0, "flight_id", r.spec.flight_id)
        parts.append(df)
        meta.append(r.manifest_row())
    table = as_table(pd.concat(parts, ignore_index=True)) if parts else pd.DataFrame(columns=TABLE_COLUMNS)
    return table, pd.DataFrame(meta)


FRESH = "in_distribution_fresh"
"""The set of fresh flights of the training settings themselves (``generalize.in_distribution_flights``)."""
GENERALIZE_KEYS = ["seed", "flights", "in_distribution_flights", "sets", "real_logs"]
"""The keys of params ``generalize`` (read by the simulate_tests and generalize stages)."""


SET_BATCHES = 2
"""Each test set's flights are integrated in this many batches of similar length (both cores of a
2-core machine busy); a constant, so the flights never depend on the number of workers."""


def simulate_test_sets(simulate: Mapping[str, Any], airframes: Mapping[str, Any], generalize: Mapping[str, Any],
              parallel=None) -> dict[str, dict]:
    """Every simulated test set of the ``generalize`` block: {name: {"table", "meta", "changed",
    "flights", "note"}}, first :data:`FRESH` (when ``in_distribution_flights`` > 0; changed []),
    then each ood set of ``sets``. All use ``generalize.seed``, so the fresh set's first flights
    are the ood sets' unshifted twins. Raises ParamError for a bad set or a set that shifts nothing."""
    from pipeline.sim.dataset import simulate_dataset

    g = dict(generalize or {})
    sets = g.get("sets") or {}
    if not isinstance(sets, Mapping):
        raise ParamError("generalize.sets", "must be a mapping {name: {scale: {...}, set: {...}}}")
    if int(require(g, "seed", "generalize")) == int(require(simulate, "seed", "simulate")):
        raise ParamError("generalize.seed", "must differ from simulate.seed (the test flights must be new)")
    n_fresh = int(g.get("in_distribution_flights") or 0)
    if n_fresh < 0:
        raise ParamError("generalize.in_distribution_flights", f"must be >= 0, got {n_fresh}")
    todo = [(FRESH, dict(simulate), dict(airframes), [], n_fresh, "the training settings")] if n_fresh else []
    for name, shift in sets.items():
        if str(name) == FRESH:
            raise ParamError(f"generalize.sets.{name}", "is a reserved name")
        s_sim, s_afs, changed = resolve_set(simulate, airframes, shift or {}, str(name))
        if not changed:
            raise ParamError(f"generalize.sets.{name}", "shifts nothing: every value equals training")
        todo.append((str(name), s_sim, s_afs, changed, int((shift or {}).get("flights", g.get("flights", 14))),
                     str((shift or {}).get("note", ""))))
    out = {}
    for name, s_sim, s_afs, changed, n, note in todo:
        res = simulate_dataset(s_sim, s_afs, flights=n, seed=int(g["seed"]), progress=False, parallel=parallel,
                               batches=SET_BATCHES)
        table, meta = flights_table(res)
        out[name] = {"table": table, "meta": meta, "changed": changed, "flights": n, "note": note}
    return out


def save_test_sets(sets: Mapping[str, dict], out_dir) -> None:
    """Write :func:`simulate_test_sets` to ``out_dir``: ``<name>.parquet`` (flight table),
    ``<name>_meta.parquet`` and ``sets.json`` (names in order, changed paths, flights, notes)."""
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.parquet"):
        old.unlink()
    index = {}
    for name, s in sets.items():
        s["table"].to_parquet(out / f"{name}.parquet", index=False)
        s["meta"].to_parquet(out / f"{name}_meta.parquet", index=False)
        index[name] = {k: s[k] for k in ("changed", "flights", "note")}
    (out / "sets.json").write_text(json.dumps(index, indent=2) + "\n")


def load_test_sets(out_dir) -> dict[str, dict]:
    """What :func:`save_test_sets` wrote, in the same form as :func:`simulate_test_sets`."""
    import json
    from pathlib import Path

    out = Path(out_dir)
    index = json.loads((out / "sets.json").read_text())
    return {name: {**info, "table": pd.read_parquet(out / f"{name}.parquet"),
                   "meta": pd.read_parquet(out / f"{name}_meta.parquet")} for name, info in index.items()}
