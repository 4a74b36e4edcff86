"""hexfdi: motor fault detection and isolation for multirotor UAVs.

Sub-packages:
    sim      6-DOF multirotor simulator (airframes, dynamics, PX4-like control, faults, missions)
    sources  readers that turn simulated CSV (and later PX4 ULog) into the flight table
    stages   one module per DVC stage
    models   the detector and its baselines
"""

__version__ = "0.1.0"
