"""The ``hexfdi autopilot`` options (also ``python -m pipeline.autopilot``): argparse arguments
and the :class:`~pipeline.autopilot.runner.AutopilotConfig` they make. Defaults are the runner's
and the streams module's (PX4 and ArduPilot facts with their sources); the simulated flight reads
params.yaml's ``simulate`` block and ``airframes`` (or ``--params``)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from pipeline.autopilot import streams as S
from pipeline.autopilot.endpoint import ACK_CHOICES

HELP = ("a simulated PX4 / ArduPilot autopilot on a MAVLink link, fed by the simulator, a ULog or a tlog "
        "(the flight is computed before it is served: commands are answered, never flown)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", nargs="?", default="sim", help="sim (default), ulog:FILE or tlog:FILE")
    p.add_argument("--connect", default="udpout:127.0.0.1:14540",
                   help="pymavlink connection string (default udpout:127.0.0.1:14540, PX4 SITL's onboard port)")
    p.add_argument("--flavour", choices=["px4", "ardupilot"], default="px4",
                   help="px4 (ATTITUDE + ATTITUDE_TARGET) or ardupilot (ATTITUDE + PID_TUNING at SRx_EXTRA1)")
    p.add_argument("--mode", choices=list(S.MODES), default="onboard",
                   help="PX4 MAVLink mode, its default rates: onboard ATTITUDE 100 Hz / ATTITUDE_TARGET 10 Hz, "
                        "normal 15 / 2, onboard_low_bandwidth 20 / 2")
    p.add_argument("--speed", type=float, default=1.0, help="sim seconds per wall second (default 1)")
    p.add_argument("--start", type=float, dest="start_s", help="serve from this time (s; sim: since arming, logs: "
                                                               "since the log start)")
    p.add_argument("--end", type=float, dest="end_s", help="serve up to this time (s, same clock)")
    p.add_argument("--ignore-511", action="store_true", dest="ignore_511",
                   help="SET_MESSAGE_INTERVAL gets no COMMAND_ACK and changes nothing (default rates stay)")
    p.add_argument("--command-ack", choices=list(ACK_CHOICES), default="accepted", dest="command_ack",
                   help="answer NAV_LAND / NAV_RETURN_TO_LAUNCH / DO_FLIGHTTERMINATION ACCEPTED (default), "
                        "DENIED, or not at all; the flight goes on unchanged either way")
    p.add_argument("--reboot-at", type=float, dest="reboot_at_s",
                   help="flight-controller reboot at this time (s, same clock as --start): silent, then "
                        "time_boot_ms restarts and every 511 interval is forgotten")
    p.add_argument("--reboot-silence", type=float, default=2.0, dest="reboot_silence_s",
                   help="how long a reboot is silent (s, sim time; default 2)")
    p.add_argument("--garbage-rate", type=float, default=0.0, dest="garbage_rate_hz",
                   help="garbage packets per sim second: random bytes, unknown message ids, another system's "
                        "ATTITUDE, a GCS HEARTBEAT, an ardupilotmega-only message, cut frames (default 0)")
    p.add_argument("--garbage-seed", type=int, default=0, dest="garbage_seed")
    p.add_argument("--target-time-zero", action="store_true", dest="target_time_zero",
                   help="ATTITUDE_TARGET.time_boot_ms 0, as PX4 sends it with no attitude setpoint (Acro)")
    p.add_argument("--extra1-hz", type=float, default=S.ARDUPILOT_EXTRA1_HZ, dest="extra1_hz",
                   help=f"ardupilot: SRx_EXTRA1 (ATTITUDE, PID_TUNING), default {S.ARDUPILOT_EXTRA1_HZ:g} Hz")
    p.add_argument("--ext-stat-hz", type=float, default=S.ARDUPILOT_EXT_STAT_HZ, dest="ext_stat_hz",
                   help=f"ardupilot: EXTENDED_SYS_STATE rate, default {S.ARDUPILOT_EXT_STAT_HZ:g} Hz")
    p.add_argument("--pid-mask", type=int, default=S.ARDUPILOT_PID_MASK, dest="pid_mask",
                   help="ardupilot: GCS_PID_MASK, bit 0 roll, 1 pitch, 2 yaw (default 7)")
    p.add_argument("--summary", dest="summary_path", help="write the JSON summary here (at the start and the end)")
    g = p.add_argument_group("sim source")
    g.add_argument("--mission", default="hover", help="hover (default), waypoints, yaw_turns, survey, manual_*")
    g.add_argument("--seed", type=int, default=1)
    g.add_argument("--airframe", help="default: simulate.airframe (typhoon_h480)")
    g.add_argument("--fault-motor", type=int, default=1, dest="fault_motor", help="0 healthy, 1..N (default 1)")
    g.add_argument("--onset-s", type=float, dest="onset_s", help="fault onset, s since arming (default: drawn)")
    g.add_argument("--severity", type=float, default=0.0, help="remaining thrust fraction, 0 = stop (default)")
    g.add_argument("--duration-s", type=float, dest="duration_s", help="planned flight end, s since arming")
    g.add_argument("--params", help="params.yaml with the simulate block and airframes (default: the project's)")


def config_from_args(args: argparse.Namespace):
    from pipeline.autopilot.runner import AutopilotConfig
    from pipeline.autopilot.sources import SimFlight

    simulate = airframes = None
    if args.params:
        from pipeline.common.params import block, load_params

        params = load_params(args.params)
        simulate, airframes = block(params, "simulate"), params.get("airframes")
    flight = SimFlight(mission=args.mission, seed=args.seed, fault_motor=args.fault_motor, onset_s=args.onset_s,
                       severity=args.severity, duration_s=args.duration_s, airframe=args.airframe,
                       simulate=simulate, airframes=airframes)
    keys = ("connect", "flavour", "mode", "speed", "start_s", "end_s", "ignore_511", "command_ack", "reboot_at_s",
            "reboot_silence_s", "garbage_rate_hz", "garbage_seed", "target_time_zero", "extra1_hz", "ext_stat_hz",
            "pid_mask", "summary_path")
    return AutopilotConfig(source=args.source, flight=flight, **{k: getattr(args, k) for k in keys})


def run_from_args(args: argparse.Namespace) -> int:
    """Run until the flight is served, or SIGINT / SIGTERM (then the summary is still written)."""
    from pipeline.autopilot.runner import Autopilot
    from pipeline.common.errors import HexfdiError

    try:
        ap = Autopilot(config_from_args(args))
    except ValueError as exc:
        raise HexfdiError(str(exc))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    tel = ap.prepare()
    for note in tel.source.get("notes", []):
        print(f"hexfdi autopilot: warning: {tel.source.get('file', '')}: {note}", file=sys.stderr, flush=True)
    truth = ap.truth
    said = (f"fault motor {truth['fault_motor']} at {truth['onset_s']:.3f} s (time_boot_ms "
            f"{truth['onset_time_boot_ms']})" if truth and truth["fault_motor"] else "no fault")
    print(f"hexfdi autopilot: {args.flavour} serving {tel.source['kind']} to {args.connect} at {args.speed:g}x, "
          f"{(tel.end_us - tel.start_us) / 1e6:.2f} s; {said}", file=sys.stderr, flush=True)
    s = ap.run(stop)
    sent = ", ".join(f"{k} {v['count']}" for k, v in sorted(s["sent"].items()))
    print(f"hexfdi autopilot: {s['status']}: sent {sent}; {len(s['commands'])} commands received",
          file=sys.stderr, flush=True)
    return 0


def main(argv=None) -> int:
    from pipeline.common.errors import HexfdiError

    p = argparse.ArgumentParser(prog="python -m pipeline.autopilot", description=HELP)
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except HexfdiError as exc:
        print(f"hexfdi autopilot: error: {exc}", file=sys.stderr)
        return 2
