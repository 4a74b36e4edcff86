"""The ``hexfdi`` command line; each sub-command calls the same library function as its stage."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from pipeline.common.errors import HexfdiError


def _labels(path: str | None):
    """labels.csv as a frame (None without a path); a bad file is a clear error naming it."""
    if not path:
        return None
    from pipeline.sources.csv_flights import read_labels

    try:
        return read_labels(path)
    except ValueError as exc:
        raise HexfdiError(str(exc))


def _flight_inputs(p: argparse.ArgumentParser) -> None:
    """The arguments ingest and score share."""
    p.add_argument("--labels", help="labels.csv (file,fault_motor,fault_onset_s[,fault_severity]) for all inputs")
    p.add_argument("--params", help="params.yaml to read (ingest and validate blocks; default: the project's)")
    p.add_argument("paths", nargs="+", help=".ulg / .csv files or folders")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from pipeline.common.parallel import ParallelConfig
    from pipeline.common.params import block, load_params, require
    from pipeline.sim.dataset import simulate_dataset, write_dataset

    params = load_params(args.params)
    sim = block(params, "simulate")
    args.format = args.format or require(sim, "format", "simulate")
    if args.format not in ("csv", "ulog"):
        raise HexfdiError(f"simulate.format must be csv or ulog, got {args.format!r}")
    results = simulate_dataset(sim, block(params, "airframes"), flights=args.flights,
                               seed=args.seed, airframe=args.airframe, fault_motor=args.fault_motor,
                               severity=args.severity,
                               parallel=ParallelConfig.from_params(block(params, "parallel")))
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

    from pipeline.common.parallel import ParallelConfig
    from pipeline.common.params import block, load_params
    from pipeline.prep.ingest import ingest_checked, tidy_meta

    all_params = load_params(args.params)
    res = ingest_checked(args.paths, block(all_params, "ingest"), _labels(args.labels),
                         ParallelConfig.from_params(block(all_params, "parallel")), block(all_params, "validate"))
    for q in res.quarantine:
        flight = f" (flight {q['flight_id']})" if q.get("flight_id") else ""
        print(f"quarantined {q['file']}{flight}: {q['reason']}", file=sys.stderr)
    for w in res.warnings:
        print(f"warning {w.get('file', '')}: {w.get('warning', w)}", file=sys.stderr)
    if len(res.meta) == 0:
        print("hexfdi ingest: no flight could be ingested (none read, or none passed the validation suite)",
              file=sys.stderr)
        return 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res.table.sort_values(["flight_id", "t"], kind="stable").reset_index(drop=True).to_parquet(out, index=False)
    meta_path = out.with_name(out.stem + "_meta.parquet")
    tidy_meta(res.meta).to_parquet(meta_path, index=False)
    print(f"ingested {len(res.meta)} flights ({len(res.table)} rows) -> {out}, metadata -> {meta_path}; "
          f"{len(res.quarantine)} quarantined")
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hexfdi_runtime import DetectorFileError
    from pipeline.common.params import block, load_params
    from pipeline.ops.scoring import score_paths, to_csv, to_json

    params = load_params(args.params)
    try:
        report = score_paths(args.model, args.paths, _labels(args.labels), block(params, "ingest"),
                             validate=block(params, "validate"))
    except (DetectorFileError, FileNotFoundError) as exc:
        raise HexfdiError(f"--model: {exc}")
    text = to_csv(report) if args.format == "csv" else to_json(report)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    s = report["summary"]
    for w in report["warnings"]:
        print(f"warning {w.get('file', '')}: {w.get('warning', w)}", file=sys.stderr)
    for r in report["flights"]:
        if r["status"] != "scored":
            print(f"not scored ({r['status']}) {r['file']} {r['flight_id']}: {r['error']}", file=sys.stderr)
    print(f"scored {s['scored']} of {s['flights']} flights in {report['seconds']:.2f} s: {s['correct']} correct, "
          f"{s['wrong_motor']} wrong motor, {s['missed']} missed, {s['false_alarms']} false alarms, "
          f"median delay {s['median_delay_steps']} steps; {s['quarantined']} quarantined by validation",
          file=sys.stderr)
    return 0 if s["scored"] else 1


def _cmd_profile(args: argparse.Namespace) -> int:
    """numpy only: runs on a Raspberry Pi with the detector file (and optionally its sample windows)."""
    from pathlib import Path

    from pipeline.evaluation.profiling import single_thread

    single_thread()
    import json

    import numpy as np

    from hexfdi_runtime import Detector, DetectorFileError, sliding_windows
    from pipeline.evaluation.profiling import latency_table, profile

    try:
        det = Detector.load(args.model)
    except (OSError, DetectorFileError) as exc:
        raise HexfdiError(f"--model: {exc}")
    sample = Path(args.sample) if args.sample else Path(args.model).with_name("profile_windows.npz")
    if sample.exists():
        s = np.load(sample, allow_pickle=False)
        windows, labels = s["windows"][: args.windows], s["labels"][: args.windows]
        context = s["context"][: args.windows] if "context" in s.files else None
        source = str(sample)
    else:  # no recorded windows: Gaussian samples with the training statistics
        rng = np.random.default_rng(0)
        sig = rng.standard_normal((args.windows + det.P, det.n_inputs)) * det.norm_std + det.norm_mean
        windows, labels, source = np.ascontiguousarray(sliding_windows(sig, det.P)), None, "synthetic"
        context = det.context(sig)[det.P:] if det.n_context else None
    report = profile(det, np.asarray(windows, dtype=np.float32), labels, context=context)
    report["window_source"] = source
    text = json.dumps(report, indent=2, sort_keys=True, default=float) + "\n"
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    print(latency_table(report))
    return 0


def _cmd_retrain(args: argparse.Namespace) -> int:
    """Exit codes: 0 promoted, 1 failed, 2 usage, 3 nothing new, 4 not promoted, 5 locked, 6 a live DVC
    process (someone else's) holds this repository's DVC locks."""
    from pipeline.ops import retrain as rt

    try:
        code, summary = rt.retrain(args.incoming, repo=args.repo, dry_run=args.dry_run)
    except rt.RetrainLocked as exc:
        print(f"hexfdi retrain: {exc}", file=sys.stderr)
        return rt.EXIT_LOCKED
    except HexfdiError as exc:
        print(f"hexfdi retrain: failed: {exc}", file=sys.stderr)
        return rt.EXIT_FAILED
    print(rt.format_summary(summary))
    return code


def _cmd_autopilot(args: argparse.Namespace) -> int:
    from pipeline.autopilot.options import run_from_args

    return run_from_args(args)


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

    i = sub.add_parser("ingest", help="read PX4 ULog / flight CSV files and folders into the flight table; flights "
                                      "the validation suite fails are quarantined with its reason")
    i.add_argument("--out", required=True, help="output Parquet file (metadata goes to <stem>_meta.parquet)")
    _flight_inputs(i)
    i.set_defaults(func=_cmd_ingest)

    c = sub.add_parser("score", help="run the exported detector over flight logs and report a verdict per flight")
    c.add_argument("--model", required=True, help="detector.npz from the export stage")
    c.add_argument("--format", choices=["json", "csv"], default="json")
    c.add_argument("--out", help="write the report here (default: standard output)")
    _flight_inputs(c)
    c.set_defaults(func=_cmd_score)

    f = sub.add_parser("profile", help="per-window latency of the exported detector (numpy only)")
    f.add_argument("--model", required=True, help="detector.npz")
    f.add_argument("--windows", type=int, default=1000, help="number of windows to time (default 1000)")
    f.add_argument("--sample", help="labelled windows (default: profile_windows.npz beside the model; else synthetic)")
    f.add_argument("--out", help="write the latency JSON here")
    f.set_defaults(func=_cmd_profile)

    r = sub.add_parser("retrain", help="take new flight logs in, validate, add them to data/raw/real, dvc repro, "
                                       "champion gate (exit 0 promoted, 1 failed, 3 nothing new, 4 not promoted, "
                                       "5 another retrain running, 6 a DVC process of someone else's running)")
    r.add_argument("--incoming", required=True, help="folder of new .ulg / .csv logs (and their labels.csv)")
    r.add_argument("--repo", help="the hexfdi repository (default: the one around the current folder)")
    r.add_argument("--dry-run", action="store_true", dest="dry_run",
                   help="check and plan only: nothing is moved, nothing retrained")
    r.set_defaults(func=_cmd_retrain)

    m = sub.add_parser("monitor", help="the live monitor on an autopilot's MAVLink telemetry (PX4 / ArduPilot): "
                                       "alarm, STATUSTEXT, action, and a flight log that ingest reads back")
    from hexfdi_monitor.command import add_monitor_arguments

    add_monitor_arguments(m)
    m.add_argument("--params", help="params.yaml whose monitor block holds the settings (default: the project's)")
    m.set_defaults(func=_cmd_monitor)

    from pipeline.autopilot.options import HELP as AUTOPILOT_HELP
    from pipeline.autopilot.options import add_arguments as autopilot_arguments

    a = sub.add_parser("autopilot", help=AUTOPILOT_HELP)
    autopilot_arguments(a)
    a.set_defaults(func=_cmd_autopilot)
    return p


def _cmd_monitor(args: argparse.Namespace) -> int:
    """``hexfdi monitor``: the runtime's monitor with params.yaml's ``monitor`` block."""
    from hexfdi_monitor.command import run_command
    from pipeline.common.params import block, load_params

    return run_command(args, block(load_params(args.params, required=False), "monitor"))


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
