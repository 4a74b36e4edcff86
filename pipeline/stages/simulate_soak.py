"""DVC stage ``simulate_soak``: the soak's healthy flights (params ``soak``: hours, flight length,
missions, held-out seed) with the training settings -> ``data/soak/``.

A stage of its own so that a detector change does not simulate the hours again."""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.common.errors import ParamError
from pipeline.common.grid import SAMPLE_RATE_HZ
from pipeline.common.io import run_stage, stage_timer
from pipeline.common.parallel import ParallelConfig
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.evaluation.generalization import flights_table
from pipeline.soak.flights import SOAK_KEYS, soak_simulate_params

OUT = "data/soak"


def main() -> int:
    params = load_params()
    s = check_keys(block(params, "soak"), SOAK_KEYS, "soak")
    seed = int(require(s, "seed", "soak"))
    taken = {"simulate.seed": int(require(block(params, "simulate"), "seed", "simulate")),
             "generalize.seed": int(require(block(params, "generalize"), "seed", "generalize"))}
    for name, other in taken.items():
        if seed == other:
            raise ParamError("soak.seed", f"must differ from {name} ({other}): the soak's flights must be new")
    with stage_timer("simulate_soak"):
        from pipeline.sim.dataset import simulate_dataset

        sim, n = soak_simulate_params(block(params, "simulate"), s)
        res = simulate_dataset(sim, block(params, "airframes"), flights=n, seed=seed, fault_motor=0, progress=False,
                               parallel=ParallelConfig.from_params(block(params, "parallel")),
                               batches=int(require(s, "batches", "soak")))
        table, meta = flights_table(res)
        out = Path(OUT)
        out.mkdir(parents=True, exist_ok=True)
        table.to_parquet(out / "flights.parquet", index=False)
        meta.to_parquet(out / "flights_meta.parquet", index=False)
        hours = len(table) / SAMPLE_RATE_HZ / 3600.0
        print(f"simulate_soak: {n} healthy flights, {hours:.2f} airborne hours -> {OUT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
