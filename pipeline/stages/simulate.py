"""DVC stage ``simulate``: params ``simulate`` + ``airframes`` -> ``data/raw/sim/``; the batches of
flights run where params ``parallel`` says."""

from __future__ import annotations

import sys
import time

from pipeline.common.io import run_stage
from pipeline.common.parallel import ParallelConfig
from pipeline.common.params import block, load_params, require
from pipeline.sim.dataset import simulate_dataset, write_dataset
from pipeline.sim.flyability import describe_redraws, redraw_summary

OUT = "data/raw/sim"


def main() -> int:
    params = load_params()
    t0 = time.perf_counter()
    sim = block(params, "simulate")
    results = simulate_dataset(sim, block(params, "airframes"),
                               parallel=ParallelConfig.from_params(block(params, "parallel")))
    if require(sim, "format", "simulate") == "ulog":  # PX4 logs with the fault as a failure-injection command
        from pipeline.sim.ulog_writer import write_dataset_ulog

        manifest = write_dataset_ulog(results, OUT, overwrite=True)
    else:
        manifest = write_dataset(results, OUT, overwrite=True)
    dt = time.perf_counter() - t0
    print(f"simulate: {len(manifest)} flights ({manifest['fault_motor'].value_counts().sort_index().to_dict()}) "
          f"-> {OUT} in {dt:.1f} s", file=sys.stderr)
    print(describe_redraws(redraw_summary([r.spec for r in results])), file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
