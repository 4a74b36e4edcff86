"""DVC stage ``window``: split by flight, cut windows of P+1 steps, make the model's input channels
(``window.inputs``) and normalise them (train-fitted)."""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd

from pipeline.common.errors import HexfdiError
from pipeline.common.io import run_stage, save_npz, stage_timer, write_json
from pipeline.common.params import block, check_keys, load_params, require
from pipeline.prep.windowing import Context, Normalizer, check_inputs, make_windows, normalize_windows, split_flights

TABLE, META = "data/interim/valid.parquet", "data/interim/valid_meta.parquet"
WINDOWS, NORM, SPLITS = "data/processed/windows.npz", "data/processed/norm.json", "data/processed/splits.csv"


def main() -> int:
    p = check_keys(block(load_params(), "window"), ["P", "test_fraction", "seed", "inputs", "context"], "window")
    P = int(require(p, "P", "window"))
    inputs = check_inputs(str(require(p, "inputs", "window")))
    context = Context.from_params(require(p, "context", "window"))
    test_fraction, seed = float(require(p, "test_fraction", "window")), int(require(p, "seed", "window"))
    with stage_timer("window"):
        table, meta = pd.read_parquet(TABLE), pd.read_parquet(META)
        splits = split_flights(meta, test_fraction, seed)
        ids = {s: sorted(f for f, v in splits.items() if v == s) for s in ("train", "test", "unlabelled")}
        raw = {s: make_windows(table, ids[s], P, context) for s in ids}
        if len(raw["train"]) == 0:
            raise HexfdiError("window: no training windows (too few labelled flights with P + 1 steps?)")
        norm = Normalizer.fit(raw["train"].X, inputs=inputs)
        arrays = {}
        for s, w in raw.items():
            arrays.update(normalize_windows(w, norm).to_npz_dict(s))
        n_motors = int(np.nanmax(pd.to_numeric(meta["n_motors"], errors="coerce"))) if len(meta) else 0
        arrays["n_classes"] = np.array(n_motors + 1)
        arrays["P"] = np.array(P)
        save_npz(WINDOWS, **arrays)
        write_json(NORM, {**norm.to_dict(), "P": P, "n_classes": n_motors + 1, "context": context.to_dict(),
                          "airframe": sorted(set(meta["airframe"].astype(str)))})
        pd.DataFrame(sorted(splits.items()), columns=["flight_id", "split"]).to_csv(SPLITS, index=False)
        print("window: " + ", ".join(f"{s} {len(ids[s])} flights / {len(raw[s])} windows" for s in ids), file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_stage(main)
