"""DVC stage ``validate``: the Great Expectations suite on the flight table.

Failing flights are quarantined (listed with their reasons in reports/validation.json) and the
rest go on; the stage fails only when nothing valid remains or too large a fraction fails.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pandas as pd

from pipeline.common.io import run_stage, stage_timer, write_json
from pipeline.common.params import block, load_params, require_all

TABLE, META = "data/interim/flights.parquet", "data/interim/flights_meta.parquet"
OUT_TABLE, OUT_META = "data/interim/valid.parquet", "data/interim/valid_meta.parquet"
REPORT = "reports/validation.json"


def main() -> int:
    from pipeline.prep.validation import ValidationConfig, check_failed_fraction, validate_flights

    v = block(load_params(), "validate")
    cfg = ValidationConfig.from_params(require_all(v, [f.name for f in dataclasses.fields(ValidationConfig)], "validate"))
    with stage_timer("validate"):
        table, meta = pd.read_parquet(TABLE), pd.read_parquet(META)
        result = validate_flights(table, meta, cfg)
        write_json(REPORT, result.report)
        for fid, failures in sorted(result.failed.items()):
            reasons = "; ".join(sorted({f["expectation"] for f in failures}))
            print(f"validate: quarantined {fid}: {reasons}", file=sys.stderr)
        check_failed_fraction(result, cfg)
        keep = set(result.valid_ids)
        Path(OUT_TABLE).parent.mkdir(parents=True, exist_ok=True)
        table[table["flight_id"].astype(str).isin(keep)].reset_index(drop=True).to_parquet(OUT_TABLE, index=False)
        meta[meta["flight_id"].astype(str).isin(keep)].reset_index(drop=True).to_parquet(OUT_META, index=False)
        print(f"validate: {len(keep)} of {len(meta)} flights valid", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
