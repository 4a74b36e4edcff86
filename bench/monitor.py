"""The live monitor's numbers (part of `make bench`; alone: `python -m bench.monitor`).

The simulated autopilot (a process) serves a hover in real time with a motor stop at 15 s over UDP
on 127.0.0.1; the vehicle's command ``hexfdi-monitor`` (another process: only the runtime, the
monitor and pymavlink loaded, as on the Pi) monitors it with the pipeline's detector. Reported:

- receipt-to-verdict latency per used sample (from the receipt of the rates to the verdict, which
  includes the wait for the 50 Hz grid step) and tick-to-verdict (the grid step to the verdict:
  the monitor's own work), p50 / p99, us;
- the monitor's CPU share of one core at 50 Hz and its peak resident memory (MB: the monitor
  process's own, :class:`PeakRss`);
- the alarm time against offline scoring of the same flight: the autopilot's topics put on a 50 Hz
  grid by zero-order hold in its own clock from the monitor's first used sample, scanned by the
  runtime; the difference in 20 ms samples (target: at most one).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = {"mission": "hover", "seed": 3, "fault_motor": 3, "onset_s": 15.0, "duration_s": 17.5}


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vm_hwm_kb(status: str) -> int | None:
    """The ``VmHWM`` line of a ``/proc/<pid>/status`` text: the peak resident set of the process's
    memory image (since its exec), kB; None when the text has none (a zombie holds no memory)."""
    for line in status.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return None


def _read_vm_hwm_kb(pid: int) -> int | None:
    try:
        return vm_hwm_kb(Path(f"/proc/{pid}/status").read_text())
    except OSError:
        return None


class PeakRss:
    """The peak resident memory of a child process itself: its ``VmHWM`` (/proc/<pid>/status, Linux)
    read every ``interval_s`` seconds in a thread until the process exits (a zombie has no
    ``VmHWM``); its last reading before the exit is the peak. ``wait4``'s ``ru_maxrss`` is not: on
    Linux it keeps the high-water mark of the memory image the child had before its exec, the
    forking process's (the bench's, after it has trained detectors: gigabytes). Start it right
    after the child starts; :meth:`stop` before reaping the child (its pid stays its own)."""

    def __init__(self, pid: int, interval_s: float = 0.02):
        self.pid, self.interval_s, self.peak_kb = pid, interval_s, None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name=f"peak-rss-{pid}", daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while True:
            kb = _read_vm_hwm_kb(self.pid)
            if kb is None:
                return
            self.peak_kb = kb if self.peak_kb is None else max(self.peak_kb, kb)
            if self._stop.wait(self.interval_s):
                return

    def stop(self, timeout_s: float = 30.0) -> float | None:
        """Wait up to ``timeout_s`` for the process to exit (then stop watching it); its peak
        resident memory, MB (1024 kB), or None if it was never read."""
        self._thread.join(timeout_s)
        self._stop.set()
        self._thread.join()
        return None if self.peak_kb is None else round(self.peak_kb / 1024, 1)


def offline_alarm_ms(detector, flight: dict, first_ms: int) -> int | None:
    """The alarm time (the autopilot's ms) of scanning the flight's topics on a 50 Hz grid from
    ``first_ms`` (zero-order hold, the ULog reader's rule), or None without an alarm."""
    from pipeline.autopilot import SimFlight
    from pipeline.autopilot.sources import sim_telemetry
    from pipeline.sources.ulog import resample_zoh

    tel = sim_telemetry(SimFlight(**flight))
    grid_us = np.arange(first_ms * 1000, tel.end_us, 20000, dtype=np.int64)
    rows = [resample_zoh(topic.t_us, topic.values, grid_us)[0] for topic in (tel.rates, tel.setpoints)]
    scan = detector.scan_arrays(np.hstack(rows))
    return int(grid_us[scan.alarm_step] // 1000) if scan.alarm else None


def bench_monitor(model: Path = ROOT / "models" / "detector.npz") -> dict:
    from hexfdi_runtime import Detector

    port = _port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    bin_dir = Path(sys.executable).parent
    with tempfile.TemporaryDirectory(prefix="hexfdi-bench-monitor-") as tmp:
        tmp = Path(tmp)
        log, summary, ap_summary = tmp / "flight.csv", tmp / "monitor.json", tmp / "autopilot.json"
        monitor = subprocess.Popen([str(bin_dir / "hexfdi-monitor"), "--connect", f"udpin:127.0.0.1:{port}",
                                    "--model", str(model), "--log", str(log), "--summary", str(summary), "--quiet"],
                                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        peak_rss = PeakRss(monitor.pid)
        args = ["--fault-motor", str(FLIGHT["fault_motor"]), "--onset-s", str(FLIGHT["onset_s"]), "--duration-s",
                str(FLIGHT["duration_s"]), "--seed", str(FLIGHT["seed"]), "--mission", FLIGHT["mission"]]
        ap = subprocess.run([sys.executable, "-m", "pipeline.autopilot", "sim", "--connect", f"udpout:127.0.0.1:{port}",
                             "--summary", str(ap_summary), *args], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=120)
        time.sleep(0.3)
        monitor.send_signal(15)
        peak_rss_mb = peak_rss.stop()
        _, status, _ = os.wait4(monitor.pid, 0)
        monitor.returncode = os.waitstatus_to_exitcode(status)
        if ap.returncode != 0 or monitor.returncode != 0:
            raise RuntimeError(f"autopilot {ap.returncode}: {ap.stderr[-500:]}; monitor {monitor.returncode}: "
                               f"{monitor.stderr.read()[-500:]}")
        s = json.loads(summary.read_text())
        truth = json.loads(ap_summary.read_text())["truth"]
        rows = pd.read_csv(log)
    alarm = s["alarms"][0] if s["alarms"] else None
    used = rows[(rows.airborne == 1) & (rows.usable == 1)]
    first_ms = int(used.fc_time_boot_ms.iloc[0])
    offline = offline_alarm_ms(Detector.load(model), FLIGHT, first_ms)
    live_ms = alarm["fc_time_ms"] if alarm else None
    r2v, k2v = s["receipt_to_verdict_us"], s["tick_to_verdict_us"]
    return {
        "flight": f"{FLIGHT['mission']} seed {FLIGHT['seed']}, motor {FLIGHT['fault_motor']} stops at "
                  f"{FLIGHT['onset_s']:g} s, served in real time",
        "samples_used": int(s["counts"]["used"]),
        "receipt_to_verdict_us.p50": round(r2v["p50"], 1), "receipt_to_verdict_us.p99": round(r2v["p99"], 1),
        "tick_to_verdict_us.p50": round(k2v["p50"], 1), "tick_to_verdict_us.p99": round(k2v["p99"], 1),
        "cpu_share_of_one_core": round(s["cpu_share"], 4),
        "peak_rss_mb": peak_rss_mb,
        "alarm_motor": alarm["motor"] if alarm else 0,
        "alarm_delay_ms": live_ms - truth["onset_time_boot_ms"] if alarm else None,
        "offline_alarm_delay_ms": offline - truth["onset_time_boot_ms"] if offline is not None else None,
        "live_minus_offline_samples": (live_ms - offline) / 20 if alarm and offline is not None else None,
    }


def main() -> None:
    model = ROOT / "models" / "detector.npz"
    if not model.exists():
        print("monitor: models/detector.npz not found; run `make run` first")
        return
    for k, v in bench_monitor(model).items():
        print(f"monitor.{k}: {v}")


if __name__ == "__main__":
    main()
