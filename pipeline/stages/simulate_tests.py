"""DVC stage ``simulate_tests``: the generalize stage's simulated test sets (params ``generalize``:
the fresh in-distribution flights and every ood set) -> ``data/test_sets/``.

A stage of its own so that changing the detector (fit, alarm, window) does not simulate them again;
``python -m pipeline.stages.study`` reads them too."""

from __future__ import annotations

import sys

from pipeline.common.io import run_stage, stage_timer
from pipeline.common.parallel import ParallelConfig
from pipeline.common.params import block, check_keys, load_params
from pipeline.evaluation.generalization import GENERALIZE_KEYS, save_test_sets, simulate_test_sets

OUT = "data/test_sets"


def main() -> int:
    params = load_params()
    g = check_keys(block(params, "generalize"), GENERALIZE_KEYS, "generalize")
    with stage_timer("simulate_tests"):
        sets = simulate_test_sets(block(params, "simulate"), block(params, "airframes"), g,
                                  parallel=ParallelConfig.from_params(block(params, "parallel")))
        save_test_sets(sets, OUT)
        print(f"simulate_tests: {len(sets)} sets, {sum(s['flights'] for s in sets.values())} flights -> {OUT}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
