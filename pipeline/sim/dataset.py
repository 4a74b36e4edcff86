"""Generate a simulated dataset on disk: one CSV per flight plus ``manifest.csv``.

This is the one function the ``simulate`` DVC stage and ``hexfdi simulate`` both call.
CSV columns (DESIGN.md): ``t`` (s) and the six rates (rad/s) and ``label``; the manifest holds
one row of flight metadata per flight (``file`` names its CSV).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from pipeline.common.errors import ParamError
from pipeline.common.parallel import ParallelConfig
from pipeline.common.params import require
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
    (sorted by it, cut where the batches' costs balance: :func:`balanced_batch_sizes`) instead of
    ``batch_size`` in order -- long flights of different lengths waste less of each batch's steps,
    and two batches keep two workers busy; results stay in flight order.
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
    res = simulate_flights([specs[i] for i in order], af, cfg, progress=progress, parallel=parallel,
                           batch_sizes=balanced_batch_sizes([specs[i].end_s for i in order], int(batches)))
    out: list = [None] * len(specs)
    for i, r in zip(order, res):
        out[i] = r
    return out


STEP_COST_FLIGHTS = 90.0
"""A batch's fixed cost per rate-loop step (numpy's per-call overhead) in flights' worth of
arithmetic (measured: about 450 us per step plus 5 us per flight flying, on a 2-core x86 machine);
only the split of :func:`balanced_batch_sizes` uses it, never a flight's numbers."""


def balanced_batch_sizes(end_s: Sequence[float], batches: int) -> list[int]:
    """Sizes of ``batches`` consecutive batches of flights sorted by planned length ``end_s`` (s,
    not decreasing) that balance the batches' integration cost: a batch steps to its longest
    flight and drops each flight at its end (:func:`pipeline.sim.simulator.simulate_flights`),
    so it costs about ``STEP_COST_FLIGHTS * max(end_s) + sum(end_s)``; the split minimises the
    costliest batch. Every batch gets two flights or more (fewer batches when there are fewer
    than ``2 * batches`` flights): a flight integrated alone takes another numpy path, so with
    two or more per batch no flight's numbers depend on the split. Ties go to the earliest cut."""
    n, k = len(end_s), max(1, min(int(batches), len(end_s) // 2))
    if n < 2 or k == 1:
        return [n] if n else []
    prefix = np.concatenate([[0.0], np.cumsum(np.asarray(end_s, dtype=float))])

    def cost(a: int, b: int) -> float:                      # flights a .. b-1
        return STEP_COST_FLIGHTS * float(end_s[b - 1]) + float(prefix[b] - prefix[a])

    # best[j][b]: the least costliest-batch of flights 0 .. b-1 in j batches; cut[j][b]: its last batch's start
    inf = math.inf
    best = [[inf] * (n + 1) for _ in range(k + 1)]
    cut = [[0] * (n + 1) for _ in range(k + 1)]
    best[0][0] = 0.0
    for j in range(1, k + 1):
        for b in range(2 * j, n + 1):
            for a in range(2 * (j - 1), b - 1):
                c = max(best[j - 1][a], cost(a, b))
                if c < best[j][b]:
                    best[j][b], cut[j][b] = c, a
    sizes, b = [], n
    for j in range(k, 0, -1):
        a = cut[j][b]
        sizes.append(b - a)
        b = a
    return sizes[::-1]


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
