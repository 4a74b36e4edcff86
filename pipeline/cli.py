"""The ``hexfdi`` command line; each sub-command calls the same library function as its stage."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from pipeline.errors import HexfdiError


def _cmd_simulate(args: argparse.Namespace) -> int:
    from pipeline.params import block, load_params
    from pipeline.sim.dataset import simulate_dataset, write_dataset

    params = load_params(args.params)
    sim = block(params, "simulate")
    args.format = args.format or sim.get("format", "csv")
    if args.format not in ("csv", "ulog"):
        raise HexfdiError(f"simulate.format must be csv or ulog, got {args.format!r}")
    results = simulate_dataset(sim, block(params, "airframes"), flights=args.flights,
                               seed=args.seed, airframe=args.airframe, fault_motor=args.fault_motor,
                               severity=args.severity)
    if args.format == "ulog":
        from pipeline.sim.ulog_writer import write_dataset_ulog

        manifest = write_dataset_ulog(results, args.out, overwrite=args.force)
    else:
        manifest = write_dataset(results, args.out, overwrite=args.force)
    counts = manifest["fault_motor"].value_counts().sort_index().to_dict()
    print(f"wrote {len(manifest)} flights to {args.out} (flights per fault motor, 0 = healthy: {counts})")
    return 0


def _cmd_ingest(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pipeline.ingest import ingest_paths, tidy_meta
    from pipeline.params import block, load_params
    from pipeline.sources.csv_flights import read_labels

    params = block(load_params(args.params), "ingest")
    labels = None
    if args.labels:
        try:
            labels = read_labels(args.labels)
        except ValueError as exc:
            raise HexfdiError(str(exc))
    res = ingest_paths(args.paths, params, labels)
    for q in res.quarantine:
        print(f"quarantined {q['file']}: {q['reason']}", file=sys.stderr)
    for w in res.warnings:
        print(f"warning {w.get('file', '')}: {w.get('warning', w)}", file=sys.stderr)
    if len(res.meta) == 0:
        print("hexfdi ingest: no file could be ingested", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res.table.sort_values(["flight_id", "t"], kind="stable").reset_index(drop=True).to_parquet(out, index=False)
    meta_path = out.with_name(out.stem + "_meta.parquet")
    tidy_meta(res.meta).to_parquet(meta_path, index=False)
    print(f"ingested {len(res.meta)} flights ({len(res.table)} rows) -> {out}, metadata -> {meta_path}; "
          f"{len(res.quarantine)} quarantined")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hexfdi", description="Motor fault detection and isolation for multirotors.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate flights to CSV files plus manifest.csv")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--flights", type=int, help="number of flights (default: the params.yaml dataset)")
    s.add_argument("--seed", type=int, help="dataset seed (default: simulate.seed)")
    s.add_argument("--airframe", help="airframe name (typhoon_h480, quad_x, or one from params.yaml airframes)")
    s.add_argument("--fault-motor", type=int, dest="fault_motor",
                   help="0 for healthy flights, I (1..N) for flights where motor I fails; needs --flights")
    s.add_argument("--severity", type=float, help="remaining thrust fraction of the failed motor (0 = stop)")
    s.add_argument("--format", choices=["csv", "ulog"], default=None,
                   help="csv (default: simulate.format of params.yaml) or ulog (PX4 log with the fault as a "
                        "failure-injection command, plus labels.csv)")
    s.add_argument("--params", help="params.yaml to read (default: the project's, or built-in defaults)")
    s.add_argument("--force", action="store_true", help="overwrite existing files in --out")
    s.set_defaults(func=_cmd_simulate)

    i = sub.add_parser("ingest", help="read PX4 ULog / flight CSV files and folders into the flight table")
    i.add_argument("--out", required=True, help="output Parquet file (metadata goes to <stem>_meta.parquet)")
    i.add_argument("--labels", help="labels.csv (file,fault_motor,fault_onset_s[,fault_severity]) for all inputs")
    i.add_argument("--params", help="params.yaml to read (ingest block; default: the project's)")
    i.add_argument("paths", nargs="+", help=".ulg / .csv files or folders")
    i.set_defaults(func=_cmd_ingest)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except HexfdiError as exc:
        print(f"hexfdi {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
