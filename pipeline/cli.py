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
    if args.format != "csv":
        raise HexfdiError(f"--format {args.format}: only csv is implemented so far")
    results = simulate_dataset(block(params, "simulate"), block(params, "airframes"), flights=args.flights,
                               seed=args.seed, airframe=args.airframe, fault_motor=args.fault_motor,
                               severity=args.severity)
    manifest = write_dataset(results, args.out, overwrite=args.force)
    counts = manifest["fault_motor"].value_counts().sort_index().to_dict()
    print(f"wrote {len(manifest)} flights to {args.out} (flights per fault motor, 0 = healthy: {counts})")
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
    s.add_argument("--format", choices=["csv", "ulog"], default="csv")
    s.add_argument("--params", help="params.yaml to read (default: the project's, or built-in defaults)")
    s.add_argument("--force", action="store_true", help="overwrite existing files in --out")
    s.set_defaults(func=_cmd_simulate)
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
