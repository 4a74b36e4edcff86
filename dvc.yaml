stages:
  simulate:
    cmd: python -m pipeline.stages.simulate
    deps:
      - hexfdi_runtime
      - pipeline/sim
      - pipeline/parallel.py
      - pipeline/stages/simulate.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/params.py
      - pipeline/sources/csv_flights.py
      - pipeline/sources/table.py
    params:
      - simulate
      - airframes
      - parallel
    outs:
      - data/raw/sim

  ingest:
    cmd: python -m pipeline.stages.ingest
    deps:
      - hexfdi_runtime
      - data/raw/sim
      - data/raw/real
      - pipeline/sources
      - pipeline/ingest.py
      - pipeline/parallel.py
      - pipeline/stages/ingest.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/params.py
      - pipeline/validation.py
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
      - hexfdi_runtime
      - data/interim/flights.parquet
      - data/interim/flights_meta.parquet
      - pipeline/validation.py
      - pipeline/stages/validate.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/params.py
      - pipeline/sources/table.py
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
      - pipeline/windowing.py
      - hexfdi_runtime
      - pipeline/stages/window.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/params.py
      - pipeline/sources/table.py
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
      - pipeline/augment.py
      - pipeline/stages/weights.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - hexfdi_runtime
      - pipeline/sources/table.py
      - pipeline/windowing.py
    outs:
      - reports/class_weights.json:
          cache: false

  augment:
    cmd: python -m pipeline.stages.augment
    deps:
      - data/processed/windows.npz
      - data/processed/norm.json
      - pipeline/augment.py
      - pipeline/stages/augment.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/params.py
      - hexfdi_runtime
      - pipeline/sources/table.py
      - pipeline/windowing.py
    params:
      - augment
    outs:
      - data/processed/train_aug.npz
      - data/processed/noise_sweep.npz
      - data/processed/noise.json

  pretrain:
    cmd: python -m pipeline.stages.pretrain
    deps:
      - hexfdi_runtime
      - data/processed/train_aug.npz
      - pipeline/models/lstm.py
      - pipeline/stages/pretrain.py
      - pipeline/__init__.py
      - pipeline/cost.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/params.py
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
      - pipeline/models/hybrid.py
      - pipeline/stages/fit.py
      - pipeline/__init__.py
      - pipeline/augment.py
      - pipeline/cost.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/models/lstm.py
      - pipeline/params.py
      - hexfdi_runtime
      - pipeline/sources/table.py
      - pipeline/windowing.py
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
      - pipeline/models/baselines.py
      - pipeline/cost.py
      - pipeline/stages/baselines.py
      - pipeline/__init__.py
      - pipeline/augment.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/params.py
      - hexfdi_runtime
      - pipeline/sim/airframes.py
      - pipeline/sources/table.py
      - pipeline/windowing.py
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
      - pipeline/metrics.py
      - pipeline/evaluation.py
      - pipeline/figures.py
      - pipeline/stages/evaluate.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/params.py
      - hexfdi_runtime
      - pipeline/sources/table.py
      - pipeline/windowing.py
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
      - pipeline/export.py
      - hexfdi_runtime
      - pipeline/stages/export.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/params.py
      - pipeline/sources/table.py
      - pipeline/windowing.py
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
      - hexfdi_runtime
      - pipeline/profiling.py
      - pipeline/stages/profile.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/figures.py
      - pipeline/io.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/params.py
      - pipeline/sources/table.py
      - pipeline/windowing.py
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
      - hexfdi_runtime
      - pipeline/sim
      - pipeline/generalization.py
      - pipeline/stages/simulate_tests.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/parallel.py
      - pipeline/params.py
      - pipeline/sources/table.py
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
      - pipeline/sources
      - pipeline/ingest.py
      - pipeline/generalization.py
      - pipeline/generalization_scores.py
      - hexfdi_runtime
      - pipeline/stages/generalize.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/metrics.py
      - pipeline/parallel.py
      - pipeline/params.py
      - pipeline/sim
      - pipeline/validation.py
      - pipeline/windowing.py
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
      - hexfdi_runtime
      - pipeline/sim
      - pipeline/stages/simulate_soak.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/generalization.py
      - pipeline/io.py
      - pipeline/parallel.py
      - pipeline/params.py
      - pipeline/soak_flights.py
      - pipeline/sources/table.py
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
      - pipeline/models/baselines.py
      - models/detector.npz
      - models/baselines
      - data/processed/norm.json
      - data/soak
      - data/test_sets
      - tests/data/ulog
      - pipeline/stages/soak.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/figures.py
      - pipeline/generalization.py
      - pipeline/ingest.py
      - pipeline/io.py
      - pipeline/metrics.py
      - pipeline/parallel.py
      - pipeline/params.py
      - hexfdi_runtime
      - pipeline/sim
      - pipeline/soak.py
      - pipeline/soak_flights.py
      - pipeline/sources
      - pipeline/validation.py
      - pipeline/windowing.py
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
      - hexfdi_runtime
      - pipeline/sim
      - pipeline/stages/recovery.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/figures.py
      - pipeline/io.py
      - pipeline/parallel.py
      - pipeline/params.py
      - pipeline/recovery.py
      - pipeline/recovery_metrics.py
      - pipeline/soak_flights.py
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
      - pipeline/headline.py
      - pipeline/report_tables.py
      - pipeline/stages/report.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
    outs:
      - reports/tables.md:
          cache: false
    metrics:
      - reports/headline.json:
          cache: false

  track:
    cmd: python -m pipeline.stages.track
    deps:
      - pipeline/sim/config.py
      - pipeline/sim/manual.py
      - pipeline/sim/pilot.py
      - pipeline/sim/quaternion.py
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
      - pipeline/tracking.py
      - pipeline/recovery_metrics.py
      - pipeline/models/pyfunc.py
      - pipeline/stages/track.py
      - pipeline/__init__.py
      - pipeline/errors.py
      - pipeline/io.py
      - pipeline/metrics.py
      - pipeline/models/hybrid.py
      - pipeline/models/lstm.py
      - pipeline/params.py
      - hexfdi_runtime
      - pipeline/sources/table.py
      - pipeline/windowing.py
      - pipeline/soak.py
    params:
      - params.yaml:
    outs:
      - reports/mlflow.json:
          cache: false
