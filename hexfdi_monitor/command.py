"""The ``monitor`` command: ``hexfdi-monitor`` (the vehicle's wheel:
settings from ``--settings FILE.json``) and ``hexfdi monitor`` (the project: settings from
params.yaml's ``monitor`` block): its arguments, and running it until SIGINT / SIGTERM or
``--duration``.

Exit codes: 0 stopped normally, 1 the detector file or pymavlink unusable, 2 bad usage or settings.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence

from .settings import ACTIONS, AUTOPILOTS, MonitorSettingsError, check_settings


def add_monitor_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default="udpin:0.0.0.0:14540",
                   help="pymavlink connection: udpin:0.0.0.0:14540 (default), udpout:host:port, tcp:host:port, "
                        "or a serial device (/dev/serial0) with --baud")
    p.add_argument("--baud", type=int, default=921600, help="serial baud rate (default 921600, PX4's SER_TEL2_BAUD "
                                                             "for a companion computer)")
    p.add_argument("--model", required=True, help="detector.npz")
    p.add_argument("--autopilot", choices=AUTOPILOTS, help="px4 | ardupilot | auto (default: the settings', auto)")
    p.add_argument("--action", choices=ACTIONS,
                   help="on alarm: none | statustext (default) | land | rtl | terminate (needs --allow-terminate)")
    p.add_argument("--allow-terminate", action="store_true", dest="allow_terminate",
                   help="allow --action terminate: MAV_CMD_DO_FLIGHTTERMINATION disarms, the motors stop in the air")
    p.add_argument("--log", help="write every 50 Hz sample and verdict here (CSV; events beside it as .events.jsonl)")
    p.add_argument("--summary", help="write the run's summary here (JSON) when it stops")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: run until SIGINT/SIGTERM)")
    p.add_argument("--clock-speed", type=float, dest="clock_speed",
                   help="only for an autopilot replaying N times faster than real time (default 1)")
    p.add_argument("--quiet", action="store_true", help="do not print the events")


def run_command(args: argparse.Namespace, settings: dict | None) -> int:
    """Run the monitor with ``settings`` (a ``monitor`` block) under the command-line choices."""
    block = dict(settings or {})
    for key in ("autopilot", "action", "clock_speed"):
        if getattr(args, key, None) is not None:
            block[key] = getattr(args, key)
    try:
        cfg = check_settings(block)
    except MonitorSettingsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if cfg["action"] == "terminate" and not args.allow_terminate:
        print("error: action terminate disarms the vehicle in the air (MAV_CMD_DO_FLIGHTTERMINATION); "
              "add --allow-terminate to mean it", file=sys.stderr)
        return 2
    from hexfdi_runtime.detector import Detector
    try:
        det = Detector.load(args.model, streaming=True)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    try:
        from .link import import_mavutil
        import_mavutil()
    except ImportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    from .run import run_monitor
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    echo = None if args.quiet else (lambda line: print(line, flush=True))
    print(f"hexfdi monitor: {args.connect}, detector {args.model} ({det.airframe}, {det.n_motors} motors), "
          f"action {cfg['action']}", flush=True)
    summary = run_monitor(args.model, args.connect, baud=args.baud, settings=cfg, log_path=args.log, stop=stop,
                          duration_s=args.duration, echo=echo, detector=det)
    if args.summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n")
    lat = summary["receipt_to_verdict_us"]
    print(f"stopped after {summary['wall_s']:.1f} s: {summary['rows']} samples, {summary['verdicts']} verdicts, "
          f"{len(summary['alarms'])} alarms; receipt to verdict p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us; "
          f"CPU {100 * summary['cpu_share']:.1f} % of one core", flush=True)
    return 0


def read_settings_file(path: str | None) -> dict | None:
    """A JSON ``monitor`` block (the wheel has no YAML reader); None without a path."""
    if not path:
        return None
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise MonitorSettingsError(f"{path}: cannot read the monitor settings: {e}") from None
    if not isinstance(data, dict):
        raise MonitorSettingsError(f"{path}: the monitor settings must be a JSON object")
    return data.get("monitor", data)


def main(argv: Sequence[str] | None = None, prog: str = "hexfdi-monitor") -> int:
    """``hexfdi-monitor``: the vehicle's command (settings from ``--settings``, JSON)."""
    p = argparse.ArgumentParser(prog=prog, description="The hexfdi motor-fault detector live on an autopilot's "
                                                       "MAVLink telemetry (PX4 or ArduPilot).")
    add_monitor_arguments(p)
    p.add_argument("--settings", help="the monitor settings as JSON (params.yaml's monitor block; default: the "
                                      "built-in ones, hexfdi_monitor/settings.py)")
    args = p.parse_args(argv)
    try:
        settings = read_settings_file(args.settings)
    except MonitorSettingsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run_command(args, settings)


if __name__ == "__main__":
    sys.exit(main())
