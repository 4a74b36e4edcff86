"""hexfdi: motor fault detection and isolation for multirotor UAVs (the training side).

The packages, each importing only those below it (``pyproject.toml``'s import-linter contracts):

    cli          the ``hexfdi`` command
    stages       one thin module per DVC stage (dvc.yaml)
    ops          operations: MLflow tracking and the champion gate, the retrain, scoring logs, the study
    reports      what a person reads: the headline, the thesis's tables, figures
    closedloop   the controller told of a failed motor, and the recovery study
    soak         hours of healthy flight, every alarm on them false
    models       the LSTM forecaster, the LSTM + forest detector, the baselines, the export
    evaluation   metrics, the test split, the ood sets, latency
    prep         ingest, validation, windowing, augmentation
    autopilot    a simulated PX4 / ArduPilot on a MAVLink link
    sim          the 6-DOF multirotor simulator (knows nothing of detectors)
    sources      readers that turn simulated CSV and PX4 ULog into the flight table
    common       errors, files, params.yaml, parallel work, the 50 Hz grid

The vehicle's packages, ``hexfdi_runtime`` and ``hexfdi_monitor``, import nothing of these.
"""

__version__ = "0.1.0"
