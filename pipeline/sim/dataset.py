"""Generate a simulated dataset on disk: one CSV per flight plus ``manifest.csv``.

This is the one function the ``simulate`` DVC stage and ``hexfdi simulate`` both call.
CSV columns (DESIGN.md): ``t`` (s) and the six rates (rad/s) and ``label``; the manifest holds
one row of flight metadata per flight (``file`` names its CSV).
"""

from __future__ import annotations

import dataclasses

import os
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from pipeline.errors import ParamError
from pipeline.parallel import ParallelConfig
from pipeline.params import require
from pipeline.sim.airframes import airframe_from_params
from pipeline.sim.config import sim_config_from_params
from pipeline.sim.flyability import flyable_specs
from pipeline.sim.scenario import dataset_specs, mixed_specs
from pipeline.sim.simulator import FlightResult, simulate_flights

FLOAT_FORMAT = "%.9g"  # enough digits to round-trip float32 rates exactly
MANIFEST = "manifest.csv"
_DATASET_KEYS = {"seed", "airframe", "flights_per_motor", "healthy_flights", "severity", "format", "batch_size",
                 "timing", "control", "sensors", "wind", "mission", "faults", "domain", "flyability", "drift"}


def simulate_dataset(params: Mapping[str, Any], airframes: Mapping[str, Any] | None = None, *,
                     flights: int | None = None, seed: int | None = None, airframe: str | None = None,
                     fault_motor: int | None = None, severity: float | None = None,
                     progress: bool | None = None, parallel: ParallelConfig | None = None,
                     batches: int | None = None) -> list[FlightResult]:
    """Simulate the dataset that ``params`` (the ``simulate`` block) describes.

    Without ``flights``: the default dataset (``healthy_flights`` + ``flights_per_motor`` per
    motor). With ``flights``: that many flights, all with ``fault_motor`` if given (0 = healthy),
    else cycling healthy, motor 1, ..., N. ``severity`` (remaining thrust fraction, 0 = stop)
    replaces the drawn severity of every faulty flight. Every drawn vehicle passes the flyability
    check (``flyability``; :mod:`pipeline.sim.flyability`). ``parallel`` (the ``parallel`` block)
    says where the batches of flights run; the flights are the same wherever they run.
    ``batches``: integrate the flights in this many batches of flights of similar planned length
    (sorted by it) instead of ``batch_size`` in order -- long flights of different lengths waste
    less of each batch's steps, and two batches keep two workers busy; results stay in flight order.
    """
    params = dict(params or {})
    unknown = set(params) - _DATASET_KEYS
    if unknown:
        raise ParamError("simulate", f"unknown keys {sorted(unknown)}")
    cfg = sim_config_from_params(params)
    name = airframe or params.get("airframe", "typhoon_h480")
    af = airframe_from_params(name, airframes)
    seed = int(require(params, "seed", "simulate") if seed is None else seed)
    if severity is None and params.get("severity") is not None:
        severity = float(params["severity"])
    if flights is None:
        specs = dataset_specs(seed, af.n_motors, cfg, int(require(params, "flights_per_motor", "simulate")),
                              int(require(params, "healthy_flights", "simulate")), severity)
        if fault_motor is not None:
            raise ParamError("fault_motor", "needs --flights (the default dataset has its own mix)")
    else:
        specs = mixed_specs(seed, af.n_motors, cfg, int(flights), fault_motor, severity)
    specs = flyable_specs(specs, af, cfg)
    if batches is None:
        return simulate_flights(specs, af, cfg, progress=progress, parallel=parallel)
    if int(batches) < 1:
        raise ParamError("batches", f"must be >= 1, got {batches}")
    order = sorted(range(len(specs)), key=lambda i: (specs[i].end_s, i))
    size = -(-len(specs) // int(batches))
    res = simulate_flights([specs[i] for i in order], af, dataclasses.replace(cfg, batch_size=max(size, 1)),
                           progress=progress, parallel=parallel)
    out: list = [None] * len(specs)
    for i, r in zip(order, res):
        out[i] = r
    return out


def write_dataset(results: list[FlightResult], out_dir: str | os.PathLike, overwrite: bool = False) -> pd.DataFrame:
    """Write each flight as ``<flight_id>.csv`` and the manifest; returns the manifest.

    Refuses to overwrite an existing manifest or flight file unless ``overwrite``.
    """
    out = Path(out_dir)
    names = [f"{r.spec.flight_id}.csv" for r in results]
    refuse_overwrite(out, [MANIFEST] + names, overwrite)
    rows = []
    for r, fname in zip(results, names):
        r.frame().to_csv(out / fname, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
        rows.append({**r.manifest_row(), "file": fname})
    return write_manifest(rows, out)


def refuse_overwrite(out: Path, names: list[str], overwrite: bool) -> None:
    """Create ``out``; unless ``overwrite``, refuse when any of ``names`` already exists there."""
    out.mkdir(parents=True, exist_ok=True)
    if not overwrite:
        clash = [str(out / n) for n in names if (out / n).exists()]
        if clash:
            raise ParamError("out", f"{clash[0]} already exists ({len(clash)} files would be overwritten); "
                                    "choose another folder or pass --force")


def write_manifest(rows: list[dict], out: Path) -> pd.DataFrame:
    manifest = pd.DataFrame(rows)
    manifest.to_csv(out / MANIFEST, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
    return manifest
