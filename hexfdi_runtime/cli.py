"""The command line of the vehicle's runtime: ``hexfdi-runtime`` (or ``python -m hexfdi_runtime``).

- ``hexfdi-runtime profile --model detector.npz [--windows N] [--batch N] [--out latency.json]``:
  the detector's summary and latency table (streaming ``update`` per sample and batch throughput,
  on synthetic samples: :func:`~hexfdi_runtime.profiling.profile_latency`).
- ``hexfdi-runtime score --model detector.npz [--out report.json] FLIGHT.csv...``: the verdict of
  each CSV flight (healthy, or the motor and the alarm time), as JSON. A flight CSV has a header
  with ``t`` (s, strictly increasing) and the detector's channels (``roll_rate`` ...
  ``yaw_rate_sp``, rad/s); other columns are ignored and every row is scored as the next 50 Hz
  sample (trim the log to its airborne part first; ``hexfdi score`` does that, validates the
  flights, reads PX4 logs and compares with labels). A file that cannot be scored is reported
  with its reason and the others are scored.

The live monitor on the autopilot's MAVLink telemetry is the same wheel's other command,
``hexfdi-monitor`` (its ``[monitor]`` extra, pymavlink); the runtime never imports it.

Exit codes: 0 done (score: at least one flight scored), 1 nothing scored or an unusable detector
file, 2 usage. numpy and the standard library only: never import torch, sklearn, pandas, pyarrow
or anything of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from . import __version__
from .detector import Detector
from .profiling import profile_latency


def _load(path: str, streaming: bool) -> Detector | None:
    try:
        return Detector.load(path, streaming=streaming)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return None


def _cmd_profile(args: argparse.Namespace) -> int:
    det = _load(args.model, streaming=True)
    if det is None:
        return 1
    s = det.summary()
    print(f"{s['source']}: H={s['hidden_size']} P={s['P']} trees={s['n_trees']} nodes={s['n_tree_nodes']} "
          f"params={s['n_parameters']} file={s['file_bytes']} B flops/window={s['flops_per_window']}")
    r = profile_latency(det, n_windows=args.windows, batch_size=args.batch)
    st, b = r["streaming_us"], r["batch"]
    print("| mode | mean | p50 | p90 | p99 | max |\n|---|---|---|---|---|---|")
    print(f"| streaming update, us/window | {st['mean']:.1f} | {st['p50']:.1f} | {st['p90']:.1f} | "
          f"{st['p99']:.1f} | {st['max']:.1f} |")
    print(f"\nbatch of {b['windows']}: {b['us_per_window']:.1f} us/window, {b['windows_per_s']:.0f} windows/s")
    if args.out:
        _write(args.out, json.dumps({"detector": s, **r}, indent=2, sort_keys=True) + "\n")
    return 0


def read_flight_csv(path: str | os.PathLike, channels: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``t`` (n,) s and the samples (n, len(channels)) rad/s of a flight CSV; ValueError with the
    reason when the file is not one (missing columns, a cell that is not a number, ``t`` not
    finite or not strictly increasing, no rows)."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise ValueError("empty file")
        header = [h.strip() for h in header]
        missing = [c for c in ["t", *channels] if c not in header]
        if missing:
            raise ValueError(f"missing columns {missing}")
        cols = [header.index(c) for c in ["t", *channels]]
        rows = []
        for r, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                rows.append([float(row[i]) for i in cols])
            except (ValueError, IndexError):
                bad = next((header[i] for i in cols if i >= len(row) or not _is_number(row[i])), "?")
                raise ValueError(f"row {r}: column {bad} is missing or not a number") from None
    if not rows:
        raise ValueError("no rows")
    data = np.array(rows, dtype=np.float64)
    t = data[:, 0]
    if not np.all(np.isfinite(t)):
        raise ValueError(f"t holds non-finite values (row {int(np.argmax(~np.isfinite(t))) + 2})")
    back = np.flatnonzero(~(np.diff(t) > 0))
    if back.size:
        raise ValueError(f"t is not strictly increasing (row {int(back[0]) + 3}: {t[back[0] + 1]!r} after "
                         f"{t[back[0]]!r})")
    return t, data[:, 1:]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def score_csv(det: Detector, path: str | os.PathLike, workers: int = 1) -> dict:
    """One CSV flight's verdict with the detector's alarm rule: status ``scored`` (verdict
    ``healthy`` or ``motor i``, the alarm's time ``t`` and window probability) or ``error`` (with
    the reason)."""
    out = {"file": str(path), "status": "error", "verdict": None, "alarm_motor": None, "alarm_t_s": None,
           "alarm_probability": None, "windows": 0, "duration_s": 0.0, "error": ""}
    try:
        t, signals = read_flight_csv(path, det.channels)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return {**out, "error": str(e)}
    out["duration_s"] = float(t[-1] - t[0])
    bad = ~np.isfinite(signals).all(axis=1)
    if bad.any():
        return {**out, "error": f"{int(bad.sum())} rows with NaN/inf rates (first at t={t[np.argmax(bad)]:.2f} s)"}
    if len(t) < det.window_length:
        return {**out, "error": f"fewer than {det.window_length} samples"}
    scan = det.scan_arrays(signals, exact_probability=False, workers=workers)
    out.update(status="scored", windows=len(t) - det.P)
    if scan.alarm:
        out.update(verdict=f"motor {scan.alarm_motor}", alarm_motor=int(scan.alarm_motor),
                   alarm_t_s=float(t[scan.alarm_step]),
                   alarm_probability=float(scan.probability[scan.alarm_step - det.P]))
    else:
        out.update(verdict="healthy", alarm_motor=0)
    return out


def _cmd_score(args: argparse.Namespace) -> int:
    det = _load(args.model, streaming=False)
    if det is None:
        return 1
    workers = args.workers or max(1, min(os.cpu_count() or 1, 4))
    flights = [score_csv(det, p, workers) for p in args.flights]
    report = {"model": str(args.model), "airframe": det.airframe, "n_motors": det.n_motors,
              "alarm_rule": det.alarm_config, "flights": flights}
    text = json.dumps(report, indent=2, sort_keys=True, allow_nan=False) + "\n"
    if args.out:
        _write(args.out, text)
    else:
        sys.stdout.write(text)
    scored = [f for f in flights if f["status"] == "scored"]
    for f in flights:
        if f["status"] != "scored":
            print(f"not scored {f['file']}: {f['error']}", file=sys.stderr)
    alarms = sum(1 for f in scored if f["alarm_motor"])
    print(f"scored {len(scored)} of {len(flights)} flights: {alarms} with an alarm", file=sys.stderr)
    return 0 if scored else 1


def _write(path: str, text: str) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hexfdi-runtime",
                                description="The hexfdi motor-fault detector on the vehicle (numpy only).")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("profile", help="the detector's summary and latency table")
    f.add_argument("--model", required=True, help="detector.npz")
    f.add_argument("--windows", type=_positive, default=1000, help="streamed windows to time (default 1000)")
    f.add_argument("--batch", type=_positive, default=1000, help="windows of the timed batch (default 1000)")
    f.add_argument("--out", help="also write the numbers as JSON here")
    f.set_defaults(func=_cmd_profile)
    s = sub.add_parser("score", help="the verdict of each CSV flight, as JSON")
    s.add_argument("--model", required=True, help="detector.npz")
    s.add_argument("--out", help="write the report here (default: standard output)")
    s.add_argument("--workers", type=_positive, help="processes for a long flight (default: the CPUs, at most 4)")
    s.add_argument("flights", nargs="+", metavar="FLIGHT.csv", help="flight CSV files")
    s.set_defaults(func=_cmd_score)
    return p


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return v


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
