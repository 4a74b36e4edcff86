stages:
  simulate:
    cmd: python -m pipeline.stages.simulate
    deps:
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/sim/airframes.py
      - pipeline/sim/config.py
      - pipeline/sim/control.py
      - pipeline/sim/dataset.py
      - pipeline/sim/dynamics.py
      - pipeline/sim/flyability.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/response_hooks.py
      - pipeline/sim/scenario.py
      - pipeline/sim/simulator.py
      - pipeline/sim/sticks.py
      - pipeline/sim/ulog_writer.py
      - pipeline/sources/csv_flights.py
      - pipeline/sources/table.py
      - pipeline/stages/simulate.py
    params:
      - simulate
      - airframes
      - parallel
    outs:
      - data/raw/sim

  ingest:
    cmd: python -m pipeline.stages.ingest
    deps:
      - data/raw/sim
      - data/raw/real
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/prep/ingest.py
      - pipeline/prep/validation.py
      - pipeline/sources/csv_flights.py
      - pipeline/sources/table.py
      - pipeline/sources/ulog.py
      - pipeline/stages/ingest.py
    params:
      - ingest
      - parallel
    outs:
      - data/interim/flights.parquet
      - data/interim/flights_meta.parquet
      - reports/ingest.json:
          cache: false

  validate:
    cmd: python -m pipeline.stages.validate
    deps:
      - data/interim/flights.parquet
      - data/interim/flights_meta.parquet
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/prep/validation.py
      - pipeline/sources/table.py
      - pipeline/stages/validate.py
    params:
      - validate
    outs:
      - data/interim/valid.parquet
      - data/interim/valid_meta.parquet
      - reports/validation.json:
          cache: false

  window:
    cmd: python -m pipeline.stages.window
    deps:
      - data/interim/valid.parquet
      - data/interim/valid_meta.parquet
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/prep/windowing.py
      - pipeline/sources/table.py
      - pipeline/stages/window.py
    params:
      - window
    outs:
      - data/processed/windows.npz
      - data/processed/norm.json
      - data/processed/splits.csv

  weights:
    cmd: python -m pipeline.stages.weights
    deps:
      - data/processed/windows.npz
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/io.py
      - pipeline/prep/augment.py
      - pipeline/prep/windowing.py
      - pipeline/sources/table.py
      - pipeline/stages/weights.py
    outs:
      - reports/class_weights.json:
          cache: false

  augment:
    cmd: python -m pipeline.stages.augment
    deps:
      - data/processed/windows.npz
      - data/processed/norm.json
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/prep/augment.py
      - pipeline/prep/windowing.py
      - pipeline/sources/table.py
      - pipeline/stages/augment.py
    params:
      - augment
    outs:
      - data/processed/train_aug.npz
      - data/processed/noise_sweep.npz
      - data/processed/noise.json

  pretrain:
    cmd: python -m pipeline.stages.pretrain
    deps:
      - data/processed/train_aug.npz
      - pipeline/__init__.py
      - pipeline/common/cost.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/models/lstm.py
      - pipeline/stages/pretrain.py
    params:
      - pretrain
    outs:
      - models/forecaster
      - reports/pretrain.json:
          cache: false
    plots:
      - reports/plots/pretrain_loss.csv:
          cache: false
          x: epoch
          y: val_loss

  fit:
    cmd: python -m pipeline.stages.fit
    deps:
      - data/processed/train_aug.npz
      - reports/class_weights.json
      - models/forecaster
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/cost.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/augment.py
      - pipeline/prep/windowing.py
      - pipeline/sources/table.py
      - pipeline/stages/fit.py
    params:
      - fit
    outs:
      - models/detector
      - reports/fit.json:
          cache: false

  baselines:
    cmd: python -m pipeline.stages.baselines
    deps:
      - data/processed/train_aug.npz
      - data/processed/windows.npz
      - data/processed/noise_sweep.npz
      - data/processed/norm.json
      - reports/class_weights.json
      - models/forecaster
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/cost.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/models/baselines/__init__.py
      - pipeline/models/baselines/base.py
      - pipeline/models/baselines/forests.py
      - pipeline/models/baselines/logistic.py
      - pipeline/models/baselines/registry.py
      - pipeline/models/baselines/residual.py
      - pipeline/models/baselines/svm.py
      - pipeline/models/baselines/torch_nets.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/augment.py
      - pipeline/prep/windowing.py
      - pipeline/sim/airframes.py
      - pipeline/sources/table.py
      - pipeline/stages/baselines.py
    params:
      - baselines
      - fit.seed
      - simulate.airframe
      - airframes
    outs:
      - models/baselines
      - data/processed/baseline_predictions.npz
      - reports/baselines.json:
          cache: false

  evaluate:
    cmd: python -m pipeline.stages.evaluate
    deps:
      - reports/fit.json
      - reports/pretrain.json
      - data/processed/windows.npz
      - data/processed/noise_sweep.npz
      - data/processed/baseline_predictions.npz
      - data/interim/valid.parquet
      - reports/baselines.json
      - models/forecaster
      - models/detector
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/evaluation/alarm.py
      - pipeline/evaluation/evaluate.py
      - pipeline/evaluation/metrics.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/windowing.py
      - pipeline/reports/figures.py
      - pipeline/sources/table.py
      - pipeline/stages/evaluate.py
    params:
      - alarm
    plots:
      - reports/plots/confusion_lstm_rf.json:
          cache: false
          template: confusion
          x: predicted
          y: actual
      - reports/plots/noise.json:
          cache: false
          x: level
          y: balanced_accuracy
    outs:
      - reports/metrics.json:
          cache: false
      - reports/noise.json:
          cache: false
      - reports/figures:
          cache: false

  export:
    cmd: python -m pipeline.stages.export
    deps:
      - models/forecaster
      - models/detector
      - data/processed/windows.npz
      - data/processed/norm.json
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/evaluation/alarm.py
      - pipeline/models/export.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/windowing.py
      - pipeline/sources/table.py
      - pipeline/stages/export.py
    params:
      - alarm
      - export
      - simulate.airframe
    outs:
      - models/detector.npz
      - models/profile_windows.npz
      - reports/export.json:
          cache: false

  profile:
    cmd: python -m pipeline.stages.profile
    deps:
      - models/detector.npz
      - models/profile_windows.npz
      - models/forecaster
      - models/detector
      - models/baselines
      - data/processed/norm.json
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/evaluation/profiling.py
      - pipeline/models/baselines/__init__.py
      - pipeline/models/baselines/base.py
      - pipeline/models/baselines/forests.py
      - pipeline/models/baselines/logistic.py
      - pipeline/models/baselines/registry.py
      - pipeline/models/baselines/residual.py
      - pipeline/models/baselines/svm.py
      - pipeline/models/baselines/torch_nets.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/windowing.py
      - pipeline/reports/figures.py
      - pipeline/sim/airframes.py
      - pipeline/sources/table.py
      - pipeline/stages/profile.py
    params:
      - profile
    outs:
      - reports/latency.json:
          cache: false
      - reports/latency.md:
          cache: false
      - reports/latency_by_class.png:
          cache: false

  simulate_tests:
    cmd: python -m pipeline.stages.simulate_tests
    deps:
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/evaluation/generalization.py
      - pipeline/sim/airframes.py
      - pipeline/sim/config.py
      - pipeline/sim/control.py
      - pipeline/sim/dataset.py
      - pipeline/sim/dynamics.py
      - pipeline/sim/flyability.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/response_hooks.py
      - pipeline/sim/scenario.py
      - pipeline/sim/simulator.py
      - pipeline/sim/sticks.py
      - pipeline/sources/table.py
      - pipeline/stages/simulate_tests.py
    params:
      - generalize.seed
      - generalize.flights
      - generalize.in_distribution_flights
      - generalize.sets
      - simulate
      - airframes
    outs:
      - data/test_sets

  generalize:
    cmd: python -m pipeline.stages.generalize
    deps:
      - models/detector.npz
      - models/baselines
      - data/processed/windows.npz
      - data/processed/norm.json
      - data/test_sets
      - tests/data/ulog
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/evaluation/alarm.py
      - pipeline/evaluation/generalization.py
      - pipeline/evaluation/generalization_scores.py
      - pipeline/evaluation/metrics.py
      - pipeline/models/baselines/__init__.py
      - pipeline/models/baselines/base.py
      - pipeline/models/baselines/forests.py
      - pipeline/models/baselines/logistic.py
      - pipeline/models/baselines/registry.py
      - pipeline/models/baselines/residual.py
      - pipeline/models/baselines/svm.py
      - pipeline/models/baselines/torch_nets.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/ingest.py
      - pipeline/prep/validation.py
      - pipeline/prep/windowing.py
      - pipeline/sim/airframes.py
      - pipeline/sim/config.py
      - pipeline/sim/control.py
      - pipeline/sim/dataset.py
      - pipeline/sim/dynamics.py
      - pipeline/sim/flyability.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/response_hooks.py
      - pipeline/sim/scenario.py
      - pipeline/sim/simulator.py
      - pipeline/sim/sticks.py
      - pipeline/sources/csv_flights.py
      - pipeline/sources/table.py
      - pipeline/sources/ulog.py
      - pipeline/stages/generalize.py
    params:
      - generalize
      - alarm
      - ingest
    outs:
      - reports/generalization.json:
          cache: false
      - reports/generalization.md:
          cache: false

  simulate_soak:
    cmd: python -m pipeline.stages.simulate_soak
    deps:
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/evaluation/generalization.py
      - pipeline/sim/airframes.py
      - pipeline/sim/config.py
      - pipeline/sim/control.py
      - pipeline/sim/dataset.py
      - pipeline/sim/dynamics.py
      - pipeline/sim/flyability.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/response_hooks.py
      - pipeline/sim/scenario.py
      - pipeline/sim/simulator.py
      - pipeline/sim/sticks.py
      - pipeline/soak/flights.py
      - pipeline/sources/table.py
      - pipeline/stages/simulate_soak.py
    params:                       # the keys that make the flights (the soak's scoring settings do not)
      - soak.seed
      - soak.hours
      - soak.flight_s
      - soak.mission_weights
      - soak.batches
      - simulate
      - airframes
      - generalize.seed
      - parallel
    outs:
      - data/soak

  soak:
    cmd: python -m pipeline.stages.soak
    deps:
      - models/detector.npz
      - models/baselines
      - data/processed/norm.json
      - data/soak
      - data/test_sets
      - tests/data/ulog
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/evaluation/alarm.py
      - pipeline/evaluation/generalization.py
      - pipeline/evaluation/metrics.py
      - pipeline/models/baselines/__init__.py
      - pipeline/models/baselines/base.py
      - pipeline/models/baselines/forests.py
      - pipeline/models/baselines/logistic.py
      - pipeline/models/baselines/registry.py
      - pipeline/models/baselines/residual.py
      - pipeline/models/baselines/svm.py
      - pipeline/models/baselines/torch_nets.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/prep/ingest.py
      - pipeline/prep/validation.py
      - pipeline/prep/windowing.py
      - pipeline/reports/figures.py
      - pipeline/sim/airframes.py
      - pipeline/sim/config.py
      - pipeline/sim/control.py
      - pipeline/sim/dataset.py
      - pipeline/sim/dynamics.py
      - pipeline/sim/flyability.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/response_hooks.py
      - pipeline/sim/scenario.py
      - pipeline/sim/simulator.py
      - pipeline/sim/sticks.py
      - pipeline/soak/flights.py
      - pipeline/soak/run.py
      - pipeline/soak/scoring.py
      - pipeline/sources/csv_flights.py
      - pipeline/sources/table.py
      - pipeline/sources/ulog.py
      - pipeline/stages/soak.py
    params:
      - soak
      - alarm
      - simulate.mission
      - generalize.real_logs
      - ingest
      - parallel.n_jobs
    outs:
      - reports/soak.json:
          cache: false
      - reports/soak.md:
          cache: false
      - reports/soak_worst.png:
          cache: false

  recovery:
    cmd: python -m pipeline.stages.recovery
    deps:
      - models/detector.npz
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/closedloop/checks.py
      - pipeline/closedloop/metrics.py
      - pipeline/closedloop/outcomes.py
      - pipeline/closedloop/policies.py
      - pipeline/closedloop/report.py
      - pipeline/closedloop/response.py
      - pipeline/closedloop/scenarios.py
      - pipeline/closedloop/study.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/parallel.py
      - pipeline/common/params.py
      - pipeline/reports/figures.py
      - pipeline/sim/airframes.py
      - pipeline/sim/config.py
      - pipeline/sim/control.py
      - pipeline/sim/dynamics.py
      - pipeline/sim/flyability.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/response_hooks.py
      - pipeline/sim/scenario.py
      - pipeline/sim/simulator.py
      - pipeline/sim/sticks.py
      - pipeline/soak/flights.py
      - pipeline/stages/recovery.py
    params:
      - recovery
      - simulate
      - airframes
      - soak.seed
      - soak.mission_weights
      - generalize.seed
      - parallel
    outs:
      - reports/recovery.json:
          cache: false
      - reports/recovery.md:
          cache: false
      - reports/recovery.png:
          cache: false
      - reports/recovery_flights.png:
          cache: false

  report:
    cmd: python -m pipeline.stages.report
    deps:
      - reports/metrics.json
      - reports/generalization.json
      - reports/latency.json
      - reports/export.json
      - reports/soak.json
      - reports/recovery.json
      - pipeline/__init__.py
      - pipeline/common/errors.py
      - pipeline/common/io.py
      - pipeline/reports/headline.py
      - pipeline/reports/tables.py
      - pipeline/stages/report.py
    outs:
      - reports/tables.md:
          cache: false
    metrics:
      - reports/headline.json:
          cache: false

  track:
    cmd: python -m pipeline.stages.track
    deps:
      - data/soak
      - data/processed/windows.npz
      - reports/metrics.json
      - reports/noise.json
      - reports/pretrain.json
      - reports/validation.json
      - reports/tables.md
      - reports/headline.json
      - reports/latency.json
      - reports/generalization.json
      - reports/recovery.json
      - models/detector.npz
      - models/forecaster
      - models/detector
      - data/processed/norm.json
      - data/processed/splits.csv
      - data/interim/valid.parquet
      - hexfdi_runtime/__init__.py
      - hexfdi_runtime/alarm.py
      - hexfdi_runtime/context.py
      - hexfdi_runtime/detector.py
      - hexfdi_runtime/detector_file.py
      - hexfdi_runtime/forest.py
      - hexfdi_runtime/lstm.py
      - hexfdi_runtime/parameters.py
      - hexfdi_runtime/profiling.py
      - hexfdi_runtime/scan.py
      - pipeline/__init__.py
      - pipeline/closedloop/metrics.py
      - pipeline/common/errors.py
      - pipeline/common/grid.py
      - pipeline/common/io.py
      - pipeline/common/params.py
      - pipeline/evaluation/alarm.py
      - pipeline/evaluation/metrics.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/models/pyfunc.py
      - pipeline/ops/gate.py
      - pipeline/ops/tracking.py
      - pipeline/prep/windowing.py
      - pipeline/sim/config.py
      - pipeline/sim/manual_modes.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
      - pipeline/sim/sticks.py
      - pipeline/soak/scoring.py
      - pipeline/sources/table.py
      - pipeline/stages/track.py
    params:
      - params.yaml:
    outs:
      - reports/mlflow.json:
          cache: false
