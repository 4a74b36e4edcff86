"""A simulated MAVLink autopilot (PX4 or ArduPilot flavour) for tests and demos of ``hexfdi
monitor``: it serves a simulated flight, a ULog or a tlog as ATTITUDE / ATTITUDE_TARGET (or
PID_TUNING) streams with the flight controller's stream rules, and answers commands.

Modules: :mod:`~pipeline.autopilot.telemetry` (the topics), :mod:`~pipeline.autopilot.sources`
(sim, ULog, tlog), :mod:`~pipeline.autopilot.streams` (PX4 / ArduPilot rates and 511),
:mod:`~pipeline.autopilot.endpoint` (the MAVLink link, commands, garbage),
:mod:`~pipeline.autopilot.runner` (the process), :mod:`~pipeline.autopilot.options` (the CLI
options). docs/autopilot.md has the options and what it does not do.
"""

from pipeline.autopilot.runner import Autopilot, AutopilotConfig
from pipeline.autopilot.sources import SimFlight

__all__ = ["Autopilot", "AutopilotConfig", "SimFlight"]
