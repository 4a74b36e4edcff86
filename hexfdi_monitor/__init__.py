"""The live monitor: the detector on a vehicle's MAVLink telemetry, on the companion computer.

It asks the autopilot (PX4 or ArduPilot) for its body rates and rate setpoints at 50 Hz, puts
them on the detector's 50 Hz grid by zero-order hold on the host clock, runs the detector while the
vehicle is airborne and the inputs are fresh, and on alarm tells the ground station (STATUSTEXT)
and sends the chosen action (land, return, terminate). It logs every sample and event in a flight
CSV that ``hexfdi ingest`` reads back. It cannot tell PX4's control allocation that a motor failed:
no stock MAVLink message does (docs/monitor.md).

==========  ==========================================================================
settings    the settings, their defaults (the one definition) and checks
signals     the six inputs from MAVLink messages, grid samples and their usability
core        the logic without I/O: link, airborne rule, stream requests, detector, alarm, action
log         the sample CSV and the events file
link        the pymavlink connection (the only module that imports pymavlink)
run         the loop: link + core + log until stopped, and the summary
command     the ``monitor`` command of ``hexfdi-runtime`` and ``hexfdi``
==========  ==========================================================================

pymavlink is the one addition to numpy (``pip install hexfdi_runtime-...whl[monitor]``).
"""

from .core import MonitorCore, Outgoing
from .settings import ACTIONS, DEFAULT_MONITOR, MonitorSettingsError, check_settings
from .signals import InputSampler, Sample

__all__ = ["ACTIONS", "DEFAULT_MONITOR", "InputSampler", "MonitorCore", "MonitorSettingsError", "Outgoing", "Sample",
           "check_settings"]
