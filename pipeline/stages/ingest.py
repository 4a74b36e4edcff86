"""DVC stage ``ingest``: data/raw/sim + data/raw/real -> data/interim/flights{,_meta}.parquet; the
files are read where params ``parallel`` says."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from pipeline.common.errors import HexfdiError
from pipeline.common.io import run_stage, stage_timer, write_json
from pipeline.common.parallel import ParallelConfig
from pipeline.common.params import block, check_keys, load_params, require, require_all
from pipeline.prep.ingest import ingest_folder, tidy_meta
from pipeline.sources.table import concat
from pipeline.sources.ulog import UlogConfig

TABLE = "data/interim/flights.parquet"
META = "data/interim/flights_meta.parquet"
REPORT = "reports/ingest.json"


def main() -> int:
    params = load_params()
    p = check_keys(block(params, "ingest"), ["sim_dir", "real_dir", "ulog"], "ingest")
    require_all(require(p, "ulog", "ingest"), [f.name for f in dataclasses.fields(UlogConfig)], "ingest.ulog")
    par = ParallelConfig.from_params(block(params, "parallel"))
    with stage_timer("ingest"):
        res = concat([ingest_folder(require(p, "sim_dir", "ingest"), p, parallel=par),
                      ingest_folder(require(p, "real_dir", "ingest"), p, parallel=par)])
        for q in res.quarantine:
            print(f"ingest: quarantined {q['file']}: {q['reason']}", file=sys.stderr)
        if len(res.meta) == 0:
            raise HexfdiError("ingest: no flight could be read from the raw folders")
        meta = tidy_meta(res.meta)
        Path(TABLE).parent.mkdir(parents=True, exist_ok=True)
        res.table.sort_values(["flight_id", "t"], kind="stable").reset_index(drop=True).to_parquet(TABLE, index=False)
        meta.to_parquet(META, index=False)
        write_json(REPORT, {"flights": len(meta), "rows": len(res.table),
                            "by_source": meta["source"].value_counts().sort_index().to_dict(),
                            "quarantine": res.quarantine, "warnings": res.warnings})
        print(f"ingest: {len(meta)} flights, {len(res.table)} rows, {len(res.quarantine)} quarantined", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
