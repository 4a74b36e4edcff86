"""DVC stage ``simulate``: params ``simulate`` + ``airframes`` -> ``data/raw/sim/``."""

from __future__ import annotations

import sys
import time

from pipeline.params import block, load_params
from pipeline.sim.dataset import simulate_dataset, write_dataset

OUT = "data/raw/sim"


def main() -> int:
    params = load_params()
    t0 = time.perf_counter()
    results = simulate_dataset(block(params, "simulate"), block(params, "airframes"))
    manifest = write_dataset(results, OUT, overwrite=True)
    dt = time.perf_counter() - t0
    print(f"simulate: {len(manifest)} flights ({manifest['fault_motor'].value_counts().sort_index().to_dict()}) "
          f"-> {OUT} in {dt:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
