# hexfdi parameters: one block per DVC stage. Units are in the names (s, Hz, m, m/s, rad/s, deg).

# Where the per-flight work runs (pipeline/common/parallel.py): simulate's batches of flights, ingest's
# files; the results are the same whatever is set here. local: n_jobs worker processes, one numpy
# thread each (1 = in the stage's own process, no pool). dask: every worker of the Dask cluster
# whose scheduler is at scheduler_address (its workers need this package and the data at the same
# paths). With the default dataset (96 flights, one batch of batch_size 128) simulate has one task.
parallel:
  backend: local                  # local or dask
  n_jobs: 2                       # this machine's cores
  scheduler_address: null         # needed for dask, e.g. "tcp://10.0.0.5:8786"

simulate:
  seed: 2024
  airframe: typhoon_h480          # a name from `airframes` below
  flights_per_motor: 12           # faulty flights per motor (the thesis: 10 missions per motor)
  healthy_flights: 24             # demanding healthy flights (manual modes, surveys), each mission.healthy_extra_s
                                  # longer than a faulty flight; evidence:
                                  # docs/simulator.md#how-many-healthy-flights-train
  severity: null                  # null: drawn from `faults`; a number forces it (remaining thrust fraction)
  format: csv                     # csv, or ulog: PX4 logs with the fault as a failure-injection command
  batch_size: 128                 # flights integrated together as arrays
  timing:
    physics_hz: 500.0
    rate_loop_hz: 250.0           # rate, attitude and position loops
    log_hz: 50.0                  # rows of the flight table
  control:                        # PX4 parameters of the same names; Typhoon H480 rate gains
    rate_p: [0.08, 0.08, 0.2]     # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    rate_i: [0.04, 0.04, 0.1]
    rate_d: [0.001, 0.001, 0.0]
    rate_int_lim: [0.3, 0.3, 0.3]
    rate_max_deg_s: [220.0, 220.0, 200.0]
    dterm_cutoff_hz: 30.0
    att_p: [6.5, 6.5, 2.8]        # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: 0.4               # MC_YAW_WEIGHT
    pos_p: [0.95, 0.95, 1.0]      # MPC_XY_P, MPC_Z_P
    vel_p: [1.8, 1.8, 4.0]        # MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC
    vel_i: [0.4, 0.4, 2.0]
    vel_d: [0.2, 0.2, 0.0]
    vel_int_lim: 3.0              # m/s^2
    vel_max_xy_ms: 12.0
    vel_max_up_ms: 3.0
    vel_max_down_ms: 1.5
    tilt_max_deg: 45.0            # MPC_TILTMAX_AIR
    thr_min: 0.12
    thr_max: 1.0
  sensors:
    gyro_noise_density: 3.394e-4  # rad/s/sqrt(Hz)
    gyro_random_walk: 3.8785e-5   # rad/s^2/sqrt(Hz)
    gyro_bias_max_rad_s: 0.0087   # turn-on bias, uniform in +-this per axis
    gyro_cutoff_hz: 30.0          # low-pass on the rates the controller sees and logs
  wind:
    mean_max_ms: 3.0
    turbulence_std_ms: 0.5
    turbulence_tau_s: 1.0
    gust_probability: 0.5
    gust_max_ms: 3.0
    gust_duration_s: [1.0, 3.0]
  mission:
    weights: {hover: 0.2, waypoints: 0.15, yaw_turns: 0.1, survey: 0.1, manual_position: 0.2, manual_stabilized: 0.15,
              manual_acro: 0.1}           # manual_*: a pilot's stick manoeuvres in PX4's modes (pipeline/sim/pilot.py);
                                          # faults happen during them (snaps, spins, stops)
    arm_idle_s: 0.5
    takeoff_speed_ms: 1.5         # MPC_TKO_SPEED
    altitude_m: [2.5, 5.0]
    hover_settle_s: 1.0
    onset_s: [2.0, 5.0]           # fault onset after the mission part starts
    post_fault_s: 3.0             # flight ends this long after onset, or at impact
    healthy_extra_s: 20.0         # s more of their mission that healthy flights fly (manoeuvres, surveys): more healthy
                                  # demanding flight per flight simulated
    max_duration_s: 120.0         # no flight is longer; a fault onset after it is an error
    speed_ms: [1.0, 4.0]
    leg_m: [4.0, 12.0]
    yaw_rate_deg_s: [20.0, 60.0]
    yaw_step_deg: [45.0, 180.0]
    payload_kg: [0.0, 0.3]
    survey_speed_ms: [2.0, 12.0]
    survey_line_m: [30.0, 120.0]
    survey_spacing_m: [5.0, 20.0]
    acc_hor_ms2: 3.0              # MPC_ACC_HOR
    manoeuvre_weights: {roll_snap: 1.0, pitch_snap: 1.0, yaw_spin: 1.0, stop: 1.0, climb: 0.5, descend: 0.5,
                        figure_eight: 0.5, hover: 0.5}
    stick_amplitude: [0.4, 1.0]   # of full stick; >= 0.95 is pushed into the end stop
    manoeuvre_gap_s: [0.3, 1.5]
    position_mode_tau_s: [0.2, 1.7]   # stick-to-velocity lag: 1.7 s is PX4's acceleration mode (MPC_VEL_MANUAL / 2
                                      # MPC_ACC_HOR), a few tenths the older direct velocity mode
    pilot_level_per_s: 3.0        # Acro: the pilot levels at this body rate (rad/s) per rad of tilt
    land_at_end: false            # the soak's flights land (pipeline/soak/flights.py)
    land_speed_ms: 0.7            # MPC_LAND_SPEED
    log_start_fraction: 0.2       # a fifth of the logs start in flight, 1-10 s after lift-off (before the fault)
    log_start_s: [1.0, 10.0]
  drift:                          # slow healthy changes over a flight (none is a fault; pipeline/sim/config.py Drift)
    battery_sag: [0.0, 0.15]      # thrust constant lost from full to empty
    start_charge: [0.3, 1.0]      # battery charge at arming
    endurance_s: [600.0, 1200.0]  # full to empty
    payload_event_probability: 0.3    # a payload picked up or dropped in flight ...
    payload_event_kg: [0.1, 0.4]
    rotor_wear_probability: 0.3   # one rotor losing a few percent of its thrust (not a fault)
    rotor_wear: [0.0, 0.05]
    rotor_wear_ramp_s: [1.0, 30.0]
    vibration_exponent: [0.0, 1.5]    # logged noise * (thrust / hover) ** this
  faults:
    stop_fraction: 0.75           # share of the faults that are complete stops (0-1); the rest are partial thrust
                                  # losses; evidence: docs/generalization.md#the-fault-mix
    partial_severity: [0.05, 0.4] # remaining thrust fraction of partial faults (milder losses are compensated
                                  # by the controller and barely visible in the body rates)
  domain:                         # domain randomisation, drawn per flight (multipliers unless a unit is named);
    mass_scale: [0.85, 1.15]      # the controller is not told (it keeps the nominal airframe)
    inertia_scale: [0.85, 1.15]   # per axis
    k_thrust_scale: [0.9, 1.1]
    k_moment_scale: [0.85, 1.15]
    motor_tau_scale: [0.8, 1.5]
    rotor_spread: 0.05            # each rotor's thrust factor in [0.95, 1.05]
    gyro_noise_scale: [0.5, 1.5]
    gyro_bias_scale: [0.2, 1.5]
    gyro_cutoff_scale: [0.7, 1.3] # 21..39 Hz around sensors.gyro_cutoff_hz
    rate_gain_scale: [0.8, 1.2]   # rate-loop P, I, D together
    wind_scale: [0.5, 1.3]
    gust_scale: [0.5, 1.3]
    control_latency_s: [0.0, 0.008]   # 0..2 rate-loop steps of motor command delay
    log_latency_s: [0.0, 0.008]       # logged rate up to 2 steps older than the logged setpoint
    topic_rate_hz: [20.0, 60.0]       # rate and setpoint topics published at this rate (Hz), held on the 50 Hz grid
    log_noise_rad_s: [0.0, 0.6]       # white vibration noise on the logged rates (rad/s); evidence for both (the real
                                      # logs' rates and noise): docs/generalization.md#train-wide-domain-randomisation
  # Every drawn vehicle must fly like a tuned one (pipeline/sim/flyability.py): from hover, kicked, its attitude and
  # rate loops must damp the rate-loop ringing; a draw that fails is redrawn on the flight's domain stream (manifest
  # domain_redraws). Evidence: docs/simulator.md#every-drawn-vehicle-flies-like-a-tuned-one.
  flyability:
    enabled: true                 # false: no check, every draw flies
    kick_rad_s: [0.5, 0.5, 0.3]   # the hover's roll, pitch, yaw rates kicked by this (rad/s)
    early_s: [0.25, 0.5]          # ringing (RMS of the body rate's step-to-step change, rad/s) measured in this window
    late_s: [0.75, 1.0]           # ... and in this one (s after the kick)
    min_decay_per_s: 2.0          # the decay rate ln(early / late) / 0.5 s must reach this (1/s)
    max_draws: 20                 # draws per flight before giving up with an error

# Airframes (REFERENCE.md sections 3-4). A new planar layout: give `rotors: [{x, y, spin}, ...]`
# in PX4 motor order (m, spin +1 = CW seen from above) instead of `layout` and `arm_m`.
airframes:
  typhoon_h480:
    layout: hexa_x
    arm_m: 0.243
    mass_kg: 2.665
    inertia_kgm2: [0.011, 0.015, 0.021]
    k_thrust: 8.54858e-6          # N/(rad/s)^2
    k_moment: 0.06                # rotor yaw moment per N of thrust (Gazebo)
    k_moment_alloc: 0.05          # what PX4's allocation assumes
    tau_up_s: 0.0125
    tau_down_s: 0.025
    w_max_rad_s: 1500.0
    cmd_slope_rad_s: 1500.0       # w_ref = 1500 u + 100
    cmd_offset_rad_s: 100.0
    axial_zero_speed_ms: 25.0
    rotor_drag_coef: 8.06428e-4
    body_drag_coef: 0.05
  quad_x:                         # numbering PX4 4001; constants of PX4's Gazebo iris (not in REFERENCE.md)
    layout: quad_x
    arm_m: 0.255
    mass_kg: 1.5
    inertia_kgm2: [0.029125, 0.029125, 0.055225]
    k_thrust: 5.84e-6
    k_moment: 0.06
    k_moment_alloc: 0.05
    tau_up_s: 0.0125
    tau_down_s: 0.025
    w_max_rad_s: 1100.0
    cmd_slope_rad_s: 1000.0
    cmd_offset_rad_s: 100.0
    axial_zero_speed_ms: 25.0
    rotor_drag_coef: 8.06428e-4
    body_drag_coef: 0.05

ingest:
  sim_dir: data/raw/sim
  real_dir: data/raw/real
  ulog:
    sample_rate_hz: 50.0
    max_gap_s: 0.2                # a longer gap in a rate topic (or in a CSV flight's t) splits the flight
    airborne_only: true
    min_segment_s: 2.0             # shorter airborne segments are dropped (reported); validate.min_duration_s agrees

validate:
  sample_rate_hz: 50.0
  grid_tolerance_s: 0.001
  rate_limit_rad_s: 35.0          # a gyro's range, 2000 deg/s
  min_duration_s: 2.0
  max_failed_fraction: 0.5        # the stage fails when more flights than this fail
  max_rows_reported: 20

window:
  P: 3                            # windows of P + 1 steps (thesis: P = 3)
  test_fraction: 0.3              # 70/30 split by flight, stratified by fault motor
  seed: 2024
  inputs: rate_errors             # the model's channels: rates_and_setpoints (thesis) or rate_errors (rates and
                                  # rate - setpoint, rad/s); evidence: docs/generalization.md#inputs, reports/study.md
  context:                        # the flight context beside [h | X_T] (beyond the thesis): causal averages over
    error_tau_s: [0.1, 0.5, 2.0]  # the flight of rate - setpoint (rad/s), one per time constant (s), and the
    noise_tau_s: [1.0]            # rates' noise level; [] and []: the thesis's features. Evidence: reports/study.md
                                  # (no_context, context_*), docs/generalization.md#flight-context-beyond-the-thesis

augment:
  seed: 2024
  train_level: 0.0                # noise added to training copies, fraction of the channel's std
  train_copies: 0                 # noisy copies of the training windows (0: train on clean data, as the thesis)
  sweep: {start: 0.0, stop: 1.8, step: 0.2}

pretrain:                         # REFERENCE.md section 1 (lr, batch size); hidden size our choice:
  hidden_size: 32                 # LSTM units (the thesis: 256); evidence: reports/study.md (lstm_16, lstm_64),
                                  # docs/runtime.md#how-the-runtime-is-fast-and-why-the-lstm-has-32-units
  lr: 2.0e-4
  batch_size: 8
  max_epochs: 8                   # at most; early stopping after `patience` epochs without a better validation loss.
                                  # Evidence: reports/pretrain.json (epochs),
                                  # docs/pipeline.md#training-costs-behind-the-defaults
  patience: 2
  val_fraction: 0.15
  seed: 2024
  threads: 1                     # torch threads; evidence: docs/pipeline.md#training-costs-behind-the-defaults

fit:
  n_estimators: 20                # L = 20 trees, Gini, class weights w_c = n / n_c
  max_depth: null
  min_samples_leaf: 5             # training windows per leaf at least; evidence: reports/study.md (leaf_1),
                                  # docs/pipeline.md#training-costs-behind-the-defaults
  max_features: sqrt
  criterion: gini
  seed: 2024
  n_jobs: 2

# The thesis's baselines (REFERENCE.md section 1) plus a physics baseline, trained on the same
# windows, splits and class weights. Drop an entry to skip a model; settings are its constructor's.
baselines:
  - name: logistic_regression
    C: 1.0
    max_iter: 1000
  - name: svm
    C: 1.0
    kernel: rbf
    max_train_samples: 5000       # RBF SVC on a stratified subsample (stated in the report)
  - name: random_forest           # on the raw flattened window
    n_estimators: 20
    n_jobs: 2
  - name: rotation_forest         # two stages: fault or not, then which motor (aeon)
    n_estimators: 20
    max_features: sqrt            # features tried per split; docs/pipeline.md#training-costs-behind-the-defaults
    n_jobs: 2
  - name: mlp                     # 256-128-128-64, batch norm + ReLU after each linear layer
    epochs: 20
    batch_size: 256
    lr: 1.0e-3
    threads: 2
  - name: lstm_classifier         # the frozen forecaster, a linear + softmax head on h_{P+1}
    epochs: 30
    batch_size: 256
    lr: 5.0e-3
    threads: 2
  - name: rate_residual           # physics: rate tracking error vs per-motor torque signatures
    threshold_quantile: 0.999
    threshold_scale: 1.5
    score_on: latest

# The streaming alarm: k consecutive windows naming the same motor latch an alarm (runtime and
# evaluation use the same rule; metrics.json reports it beside the raw per-window verdict).
alarm:
  rule: consecutive
  k: 5                            # windows in a row naming one motor that latch the alarm; evidence: reports/soak.md
                                  # (rule trade-off), docs/generalization.md#the-soak-hours-of-healthy-flight
  min_probability: 0.85           # a window counts for the rule only when its class probability is at least this (0-1);
                                  # evidence: as for k
  startup_s: 1.0                  # windows ending in the first this many s of a sequence (take-off, a log starting in
                                  # flight) name no motor for the rule; a fault then is alarmed at >= startup_s + k
                                  # windows. Evidence:
                                  # docs/generalization.md#a-real-hexacopter-log-flown-hard-and-the-alarms-start-up-hold

export:
  parity_windows: 5000            # test windows the exported file is checked on against torch + sklearn
  profile_windows: 1000           # labelled raw test windows kept for `hexfdi profile`
  compress: true
  seed: 2024

profile:
  windows: 1000                   # per-window latency over this many test windows, one thread
  baselines: true                 # also time every baseline per window ...
  baseline_windows: 200           # ... on this many of the windows (the slower baselines: reports/latency.md)

# Out-of-distribution test sets (reports/generalization.md): the training simulator with one setting shifted beyond
# what training saw. `scale` multiplies (lists element-wise), `set` replaces; paths are
# airframe.<key> (the training airframe) or simulate.<section>.<key>.
generalize:
  seed: 4242                      # never the training seed
  flights: 14                     # per set, cycling healthy, motor 1, ..., N
  in_distribution_flights: 56     # fresh flights of the training settings (0: none): the in-distribution figure without
                                  # the luck of the test split; docs/generalization.md#in-distribution-twice
  real_logs: tests/data/ulog      # real healthy PX4 logs (airborne parts scored; every alarm is false)
  sets:                           # each beyond simulate.domain's training range of the same setting
    heavy:        {scale: {airframe.mass_kg: 1.4}}
    light:        {scale: {airframe.mass_kg: 0.7}}
    slow_motors:  {scale: {airframe.tau_up_s: 2.5, airframe.tau_down_s: 2.5}}
    noisy_gyro:   {scale: {simulate.sensors.gyro_noise_density: 2.5, simulate.sensors.gyro_random_walk: 2.5}}
    strong_gusts: {set: {simulate.wind.gust_probability: 1.0, simulate.wind.gust_max_ms: 10.0,
                         simulate.wind.turbulence_std_ms: 1.5}}
    soft_rate_gains: {scale: {simulate.control.rate_p: 0.6, simulate.control.rate_i: 0.6,
                              simulate.control.rate_d: 0.6}}
    slow_topics:  {set: {simulate.domain.topic_rate_hz: [12.0, 16.0]}}

# The soak (stages simulate_soak and soak): hours of healthy flight on which every alarm is false,
# for the shipped detector and every baseline under the alarm rule (reports/soak.md).
soak:
  seed: 5150                      # held out: never simulate.seed nor generalize.seed
  hours: 10.0                     # simulated healthy flight hours (h): 0 false alarms in 10 h bound the rate at 0.3 per
                                  # hour (95 %); the simulator's cost: `make bench` soak_flights.*,
                                  # docs/generalization.md#the-soak-hours-of-healthy-flight
  flight_s: [180.0, 300.0]        # each flight's mission part (s, after take-off), drawn per flight; it ends with a
                                  # landing
  mission_weights: {hover: 0.05, waypoints: 0.15, yaw_turns: 0.1, survey: 0.2, manual_position: 0.25,
                    manual_stabilized: 0.15, manual_acro: 0.1}
  batches: 2                      # the flights integrated in this many batches of similar length (2: both cores busy)
  rule_variants: [[5, 0.85], [4, 0.85], [6, 0.85], [6, 0.7], [7, 0.7]]   # [k, min_probability] of the trade-off in
                                  # reports/soak.md (false alarms on these hours vs right-motor flights and delay on the
                                  # test sets); a variant picked on these hours must be confirmed on another soak seed
  confidence: 0.95                # one-sided Poisson upper bound on false alarms per hour
  ood_sets: true                  # also each ood set's healthy flights (data/test_sets)
  real_logs: true                 # also the real healthy logs of generalize.real_logs of the detector's motor count

# The closed loop (stage recovery, reports/recovery.md, docs/recovery.md): the same faulty flights once per policy --
# none (nobody tells the controller), hexfdi (the exported runtime in the loop, its alarm tells it), oracle_<d> (the
# right motor d ms after the onset) -- and healthy flights (a soak sample) with hexfdi in the loop. A told controller
# drops the motor from its allocation (PX4 CA_FAILURE_MODE 1) and lands at descent_ms.
recovery:
  seed: 8080                      # held out (the healthy flights use seed + 1); never simulate/generalize/soak's seeds
  full: false                     # true: the full study (full_flights_per_scenario, full_healthy_flights): >= 200
                                  # faulty flights per airframe (reports/recovery_full.md has its command and time)
  flights_per_scenario: 6         # faulty flights per scenario, the failed motor cycling: 84 (48 hexa, 36 quad) x 7
                                  # policies, the size of make run's budget (docs/recovery.md#running-it)
  full_flights_per_scenario: 36   # full: 288 hexa and 216 quad faulty flights x 10 policies (python -m
                                  # pipeline.stages.recovery --full, reports/recovery_full.md)
  healthy_flights: 2              # soak-sample healthy flights with hexfdi in the loop (each reallocation is false)
  full_healthy_flights: 24
  healthy_flight_s: [20.0, 30.0]  # their mission parts (s), soak.mission_weights, a landing at the end
  onset_s: [1.0, 3.0]             # fault onset after the mission part starts (a scenario may set its own)
  post_fault_s: 14.0              # a faulty flight ends this long after the onset (braking from 12 m/s at 3 m/s^2, 4 s,
                                  # then 5 m down at 1 m/s fit)
  descent_ms: 1.0                 # the controlled landing's descent rate after the controller is told ...
  brake_ms2: 3.0                  # ... once it has braked to a stop at this deceleration (MPC_ACC_HOR)
  batches: 2                      # each airframe's flights in this many batches (2: both cores)
  policies:
    none: true
    hexfdi: true
    oracle_delays_ms: [0, 100, 150, 200, 500]   # the default size: hexa stops survive every oracle up to 100 ms and
                                                # fewer from 150 ms on (reports/recovery_full.md)
    full_oracle_delays_ms: [0, 40, 100, 150, 200, 300, 500, 1000]
  limits:                         # a crash: any of these
    touchdown_ms: 2.0             # ground contact faster than this (m/s)
    tilt_deg: 60.0                # tilt beyond this (PX4's FD_FAIL_R / FD_FAIL_P default)
    box_m: 10.0                   # more than this horizontally from the setpoints' path, or above the altitude
                                  # setpoint (m)
  scenarios:                      # every motor: the failed motor cycles 1..N over each scenario's flights
    hexa_hover_stop:      {airframe: typhoon_h480, mission: hover, severity: 0.0}
    hexa_hover_partial:   {airframe: typhoon_h480, mission: hover, partial: [0.05, 0.4]}
    hexa_cruise4_stop:    {airframe: typhoon_h480, mission: cruise, speed_ms: 4.0, severity: 0.0, onset_s: [3.0, 5.0]}
    hexa_cruise8_stop:    {airframe: typhoon_h480, mission: cruise, speed_ms: 8.0, severity: 0.0, onset_s: [4.0, 6.0]}
    hexa_cruise12_stop:   {airframe: typhoon_h480, mission: cruise, speed_ms: 12.0, severity: 0.0, onset_s: [5.0, 7.0]}
    hexa_gust_stop:       {airframe: typhoon_h480, mission: hover, severity: 0.0, gusts: true}
    hexa_payload_stop:    {airframe: typhoon_h480, mission: hover, severity: 0.0, payload_kg: [0.5, 0.8]}
    hexa_payload_partial: {airframe: typhoon_h480, mission: hover, partial: [0.05, 0.4], payload_kg: [0.5, 0.8]}
    quad_hover_partial:   {airframe: quad_x, mission: hover, partial: [0.5, 0.8]}
    quad_cruise4_partial: {airframe: quad_x, mission: cruise, speed_ms: 4.0, partial: [0.5, 0.8], onset_s: [3.0, 5.0]}
    quad_cruise8_partial: {airframe: quad_x, mission: cruise, speed_ms: 8.0, partial: [0.5, 0.8], onset_s: [4.0, 6.0]}
    quad_gust_partial:    {airframe: quad_x, mission: hover, partial: [0.5, 0.8], gusts: true}
    quad_payload_partial: {airframe: quad_x, mission: hover, partial: [0.5, 0.8], payload_kg: [0.3, 0.5]}
    quad_hover_stop:      {airframe: quad_x, mission: hover, severity: 0.0}   # a quad cannot hold yaw after a stop

# The live monitor on a vehicle's MAVLink telemetry (hexfdi monitor; not a stage): its settings, in seconds of the
# monitor clock and Hz. hexfdi_monitor/settings.py holds the same defaults (a test keeps them equal); the
# vehicle's wheel reads this block as JSON (hexfdi-monitor --settings). docs/monitor.md.
monitor:
  autopilot: auto               # px4 | ardupilot | auto (from the autopilot's HEARTBEAT)
  action: statustext            # on alarm: none | statustext | land | rtl | terminate (terminate needs
                                # --allow-terminate)
  max_age_s: 0.2                # an input older than this is stale: the ULog reader's rule (ingest.ulog.max_gap_s)
  min_rate_hz: 20.0             # a slower stream is not used: the training's slowest topics
                                # (simulate.domain.topic_rate_hz)
  rate_window_s: 2.0            # each stream's rate is measured over this much of the latest time
  max_rate_rad_s: 35.0          # a larger input is a glitch and not used (validate.rate_limit_rad_s)
  heartbeat_timeout_s: 3.0      # no autopilot HEARTBEAT this long: link lost (stream reset, still listening)
  heartbeat_hz: 1.0             # the monitor's own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, component 191)
  request_retry_s: 1.0          # a stream still below 50 Hz this long after a whole rate window after
  request_attempts: 3           # MAV_CMD_SET_MESSAGE_INTERVAL: ask again, at most this many times per link, then warn
  command_timeout_s: 1.0        # the action without COMMAND_ACK this long: resend (confirmation + 1),
  command_attempts: 3           # at most this many sends
  reboot_jump_s: 1.0            # the autopilot's time_boot_ms going back more than this: a reboot (reset, ask again)
  clock_speed: 1.0              # 1 on a vehicle; N only for an autopilot replaying N times faster than real time

# The robustness study (make study; not part of dvc repro): each variant changes params (dotted keys of this
# file) and runs as the DVC experiment study-<variant> (dvc exp run --temp: the real stages, tracked in MLflow);
# reports/study.md compares them; it is the evidence for the flight context defaults above
# (docs/generalization.md#the-robustness-study).
study:
  variants:
    default: {}
    no_context: {window.context: {error_tau_s: [], noise_tau_s: []}}
    context_errors_only: {window.context: {error_tau_s: [0.1, 0.5, 2.0], noise_tau_s: []}}
    context_1s: {window.context: {error_tau_s: [1.0], noise_tau_s: []}}
    inputs_raw: {window.inputs: rates_and_setpoints}
    lstm_16: {pretrain.hidden_size: 16}
    lstm_64: {pretrain.hidden_size: 64}
    window_5: {window.P: 5}
    noise_aug_0.5: {augment.train_level: 0.5, augment.train_copies: 1}
    alarm_k4: {alarm.k: 4}
    alarm_p0.7: {alarm.min_probability: 0.7}
    leaf_1: {fit.min_samples_leaf: 1}

track:
  experiment: hexfdi
  model_name: hexfdi-detector
  champion_alias: champion
  gate:                           # the challenger replaces the champion only if, on the same windows
    balanced_accuracy_margin: 0.002   # (champion's + challenger's test flights) it is worse by at most this,
    no_more_false_alarms: true        # raises no more alarm-rule false alarms per flight hour,
    latency_budget_ms: 1.0            # and its runtime streaming p50 (reports/latency.json) is within this,
    no_more_soak_false_alarms: true   # and it raises no more alarm events per hour on the soak's healthy flights
