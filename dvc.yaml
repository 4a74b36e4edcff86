stages:
  simulate:
    cmd: python -m pipeline.stages.simulate
    deps:
      - pipeline/sim
      - pipeline/stages/simulate.py
    params:
      - simulate
      - airframes
    outs:
      - data/raw/sim
