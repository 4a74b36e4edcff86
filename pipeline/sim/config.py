"""Simulator settings: every knob of the ``simulate`` block of params.yaml, with defaults.

Defaults are PX4's for the Typhoon H480 where REFERENCE.md section 4 gives them (rate gains,
gyro noise) and PX4's parameter defaults otherwise (named after the PX4 parameter they mirror).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

from pipeline.common.errors import ParamError
from pipeline.common.grid import SAMPLE_RATE_HZ
from pipeline.sim.sticks import STICK_KINDS

MISSIONS = ("hover", "waypoints", "yaw_turns", "survey", "manual_position", "manual_stabilized", "manual_acro")
"""The missions a flight can fly (params ``simulate.mission.weights``); the manual ones are a pilot's
stick manoeuvres in PX4's Position, Stabilized and Acro modes (pipeline/sim/pilot.py)."""
MANOEUVRES = STICK_KINDS
"""The stick manoeuvres of manual flight (the kinds of :func:`pipeline.sim.sticks.stick_profile`)."""


@dataclass(frozen=True)
class Timing:
    physics_hz: float = 500.0  # rigid-body integration rate
    rate_loop_hz: float = 250.0  # rate, attitude and position controllers (PX4 runs rate >= 250 Hz)
    log_hz: float = SAMPLE_RATE_HZ  # rows of the flight table (the detector's rate)


@dataclass(frozen=True)
class ControlGains:
    # Body-rate PID, normalised torque per rad/s (MC_ROLLRATE_P/I/D etc., Typhoon airframe file)
    rate_p: tuple = (0.08, 0.08, 0.2)
    rate_i: tuple = (0.04, 0.04, 0.1)
    rate_d: tuple = (0.001, 0.001, 0.0)
    rate_int_lim: tuple = (0.3, 0.3, 0.3)  # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM
    rate_max_deg_s: tuple = (220.0, 220.0, 200.0)  # MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    dterm_cutoff_hz: float = 30.0  # IMU_DGYRO_CUTOFF
    # Attitude P (MC_ROLL_P, MC_PITCH_P, MC_YAW_P) and MC_YAW_WEIGHT
    att_p: tuple = (6.5, 6.5, 2.8)
    yaw_weight: float = 0.4
    # Position / velocity (MPC_XY_P, MPC_Z_P, MPC_XY_VEL_*_ACC, MPC_Z_VEL_*_ACC)
    pos_p: tuple = (0.95, 0.95, 1.0)
    vel_p: tuple = (1.8, 1.8, 4.0)
    vel_i: tuple = (0.4, 0.4, 2.0)
    vel_d: tuple = (0.2, 0.2, 0.0)
    vel_int_lim: float = 3.0  # m/s^2, clamp of the velocity integrator
    vel_max_xy_ms: float = 12.0  # MPC_XY_VEL_MAX
    vel_max_up_ms: float = 3.0  # MPC_Z_VEL_MAX_UP
    vel_max_down_ms: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_deg: float = 45.0  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX


@dataclass(frozen=True)
class Sensors:
    gyro_noise_density: float = 3.394e-4  # rad/s/sqrt(Hz), Gazebo typhoon IMU
    gyro_random_walk: float = 3.8785e-5  # rad/s^2/sqrt(Hz)
    gyro_bias_max_rad_s: float = 0.0087  # turn-on bias drawn uniformly in +-this, per axis
    gyro_cutoff_hz: float = 30.0  # first-order low-pass on the rates the controller sees and logs


@dataclass(frozen=True)
class Wind:
    mean_max_ms: float = 3.0  # mean wind speed drawn uniformly in [0, this], random direction
    turbulence_std_ms: float = 0.5  # per-axis std of the Gauss-Markov turbulence
    turbulence_tau_s: float = 1.0  # its correlation time
    gust_probability: float = 0.5  # chance a flight has a (1 - cos) gust
    gust_max_ms: float = 3.0  # gust peak drawn in [0, this]
    gust_duration_s: tuple = (1.0, 3.0)


@dataclass(frozen=True)
class Mission:
    weights: Mapping[str, float] = field(default_factory=lambda: {"hover": 0.5, "waypoints": 0.3, "yaw_turns": 0.2})
    arm_idle_s: float = 0.5  # armed on the ground before take-off
    takeoff_speed_ms: float = 1.5  # MPC_TKO_SPEED
    altitude_m: tuple = (2.5, 5.0)  # hover altitude above ground
    hover_settle_s: float = 1.0  # after reaching altitude, before the mission part starts
    onset_s: tuple = (2.0, 5.0)  # fault onset after the mission part starts (thesis: ~5 s hover)
    post_fault_s: float = 3.0  # flight continues this long after onset (or until impact)
    healthy_extra_s: float = 0.0  # a healthy flight flies this much longer than a faulty one would
    max_duration_s: float = 120.0  # no flight is longer; an onset after it is an error
    speed_ms: tuple = (1.0, 4.0)  # waypoint leg speed
    leg_m: tuple = (4.0, 12.0)  # waypoint leg length
    yaw_rate_deg_s: tuple = (20.0, 60.0)  # yaw-turn rate
    yaw_step_deg: tuple = (45.0, 180.0)  # yaw-turn size
    payload_kg: tuple = (0.0, 0.3)  # extra mass carried, drawn per flight
    # survey: a lawn-mower pattern of lines at a drawn speed, spacing and length (MPC_ACC_HOR ramps)
    survey_speed_ms: tuple = (2.0, 12.0)
    survey_line_m: tuple = (30.0, 120.0)
    survey_spacing_m: tuple = (5.0, 20.0)
    acc_hor_ms2: float = 3.0  # MPC_ACC_HOR: the speed ramps of survey lines
    # manual flight (pipeline/sim/pilot.py): a pilot's stick manoeuvres in one of PX4's manual modes
    manoeuvre_weights: Mapping[str, float] = field(default_factory=lambda: {
        "roll_snap": 1.0, "pitch_snap": 1.0, "yaw_spin": 1.0, "stop": 1.0, "climb": 0.5, "descend": 0.5,
        "figure_eight": 0.5, "hover": 0.5})
    stick_amplitude: tuple = (0.4, 1.0)  # fraction of full stick of each manoeuvre
    manoeuvre_gap_s: tuple = (0.3, 1.5)  # sticks centred between manoeuvres
    position_mode_tau_s: tuple = (0.2, 1.7)  # Position mode's stick-to-velocity lag, drawn per flight (1.7 s:
                                             # PX4's acceleration mode, MPC_VEL_MANUAL / (2 MPC_ACC_HOR))
    pilot_level_per_s: float = 3.0  # Acro: the pilot's levelling, body rate (rad/s) per rad of tilt
    land_at_end: bool = False  # end with a descent at land_speed_ms to touchdown (no fault flights)
    land_speed_ms: float = 0.7  # MPC_LAND_SPEED
    log_start_s: tuple = (0.0, 0.0)  # the log starts this long after lift-off (drawn; 0: at arming)
    log_start_fraction: float = 0.0  # the share of flights whose log starts in flight


@dataclass(frozen=True)
class Faults:
    stop_fraction: float = 1.0  # fraction of faulty flights that are complete stops
    partial_severity: tuple = (0.3, 0.8)  # remaining thrust fraction range for partial faults


@dataclass(frozen=True)
class Domain:
    """Domain randomisation: per-flight draws, uniform in [low, high] (multipliers of the
    airframe's or the section's nominal value, unless the name has a unit). [1, 1] and [0, 0]
    switch a draw off; with every range off each flight is the nominal vehicle.

    The controller is not told: it allocates and schedules with the nominal airframe, as a PX4
    build tuned for the nominal vehicle flies a heavier or worn one."""

    mass_scale: tuple = (1.0, 1.0)         # airframe mass (payload is drawn separately)
    inertia_scale: tuple = (1.0, 1.0)      # each principal inertia, drawn per axis
    k_thrust_scale: tuple = (1.0, 1.0)     # rotor thrust constant, the whole vehicle
    k_moment_scale: tuple = (1.0, 1.0)     # rotor yaw-moment constant
    motor_tau_scale: tuple = (1.0, 1.0)    # both motor time constants (up and down)
    rotor_spread: float = 0.0              # each rotor's thrust factor in [1 - this, 1 + this]
    gyro_noise_scale: tuple = (1.0, 1.0)   # gyro white noise and random walk
    gyro_bias_scale: tuple = (1.0, 1.0)    # turn-on bias bound
    gyro_cutoff_scale: tuple = (1.0, 1.0)  # the rate filter's cutoff
    rate_gain_scale: tuple = (1.0, 1.0)    # rate-loop P, I and D together
    wind_scale: tuple = (1.0, 1.0)         # mean wind and turbulence
    gust_scale: tuple = (1.0, 1.0)         # gust peak
    control_latency_s: tuple = (0.0, 0.0)  # motor command delay, whole rate-loop steps (4 ms at 250 Hz)
    log_latency_s: tuple = (0.0, 0.0)      # logged rate older than the logged setpoint, whole rate-loop steps
    topic_rate_hz: tuple = (0.0, 0.0)      # rate of the logged rate and setpoint topics; below the log rate
                                           # the 50 Hz table holds each sample (zero-order, as ingest does);
                                           # [0, 0] or a draw >= the log rate: every log step is fresh
    log_noise_rad_s: tuple = (0.0, 0.0)    # white noise (std, rad/s) on the logged rates, per flight: vibration
                                           # that the rate filter lets through into the estimator's topic

    SCALES = ("mass_scale", "inertia_scale", "k_thrust_scale", "k_moment_scale", "motor_tau_scale",
              "gyro_noise_scale", "gyro_bias_scale", "gyro_cutoff_scale", "rate_gain_scale", "wind_scale",
              "gust_scale")


@dataclass(frozen=True)
class Flyability:
    """The check every drawn vehicle must pass (:mod:`pipeline.sim.flyability`): from hover, after a
    kick on the body rates, the attitude and rate loops must damp the rate-loop ringing at least
    ``min_decay_per_s``. Applies when ``domain`` draws anything; a draw that fails is redrawn."""

    enabled: bool = True
    kick_rad_s: tuple = (0.5, 0.5, 0.3)    # body-rate kick (roll, pitch, yaw) at the start of the check
    early_s: tuple = (0.25, 0.5)           # window (s after the kick) where the ringing is measured first ...
    late_s: tuple = (0.75, 1.0)            # ... and again; the check flies until late_s[1]
    min_decay_per_s: float = 2.0           # ln(ringing early / ringing late) / (time between the windows' centres)
    max_draws: int = 20                    # draws per flight before giving up with an error


@dataclass(frozen=True)
class Drift:
    """Slow healthy changes over a flight, drawn per flight (none of them is a fault).

    Battery: the thrust constant falls as the battery empties, ``1 - battery_sag (1 - charge)``,
    the charge starting at a drawn fraction and falling linearly over ``endurance_s``. Payload:
    with ``payload_event_probability`` a mass of ``payload_event_kg`` is picked up or dropped at a
    drawn time of the mission part. Rotor wear: with ``rotor_wear_probability`` one rotor loses a
    drawn fraction of its thrust over ``rotor_wear_ramp_s``. Vibration: the logged rates' noise
    grows with thrust, ``log_noise * (thrust / hover) ** exponent``."""

    battery_sag: tuple = (0.0, 0.0)           # thrust constant lost from full to empty
    start_charge: tuple = (1.0, 1.0)          # charge at arming (fraction)
    endurance_s: tuple = (900.0, 900.0)       # full to empty
    payload_event_probability: float = 0.0
    payload_event_kg: tuple = (0.1, 0.4)
    rotor_wear_probability: float = 0.0
    rotor_wear: tuple = (0.0, 0.05)           # fraction of one rotor's thrust lost (healthy: a few %)
    rotor_wear_ramp_s: tuple = (1.0, 30.0)
    vibration_exponent: tuple = (0.0, 0.0)    # 0: the logged noise does not depend on thrust


@dataclass(frozen=True)
class SimConfig:
    timing: Timing = field(default_factory=Timing)
    control: ControlGains = field(default_factory=ControlGains)
    sensors: Sensors = field(default_factory=Sensors)
    wind: Wind = field(default_factory=Wind)
    mission: Mission = field(default_factory=Mission)
    faults: Faults = field(default_factory=Faults)
    domain: Domain = field(default_factory=Domain)
    flyability: Flyability = field(default_factory=Flyability)
    drift: Drift = field(default_factory=Drift)
    batch_size: int = 128  # flights integrated together as arrays


_SECTIONS = {"timing": Timing, "control": ControlGains, "sensors": Sensors, "wind": Wind,
             "mission": Mission, "faults": Faults, "domain": Domain,
             "flyability": Flyability, "drift": Drift}


def _coerce(path: str, default: Any, value: Any) -> Any:
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(default):
            raise ParamError(path, f"must be a list of {len(default)} numbers, got {value!r}")
        return tuple(_coerce(f"{path}[{i}]", d, v) for i, (d, v) in enumerate(zip(default, value)))
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParamError(path, f"must be true or false, got {value!r}")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(path, f"must be a number, got {value!r}")
        if value != value or value in (float("inf"), float("-inf")):
            raise ParamError(path, f"must be finite, got {value!r}")
        return type(default)(value) if isinstance(default, float) else value
    if isinstance(default, Mapping):
        if not isinstance(value, Mapping):
            raise ParamError(path, f"must be a mapping, got {value!r}")
        return {str(k): _coerce(f"{path}.{k}", 1.0, v) for k, v in value.items()}
    return value


def _build(cls, path: str, values: Mapping[str, Any] | None):
    values = dict(values or {})
    defaults = cls()
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise ParamError(path, f"unknown keys {sorted(unknown)} (known: {sorted(names)})")
    kwargs = {k: _coerce(f"{path}.{k}", getattr(defaults, k), v) for k, v in values.items()}
    return dataclasses.replace(defaults, **kwargs)


def sim_config_from_params(block: Mapping[str, Any] | None, path: str = "simulate") -> SimConfig:
    """Build and validate a :class:`SimConfig` from a mapping shaped like params.yaml's
    ``simulate`` block (keys other than the section names are ignored here)."""
    block = block or {}
    kwargs: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        kwargs[name] = _build(cls, f"{path}.{name}", block.get(name))
    cfg = SimConfig(**kwargs, batch_size=int(block.get("batch_size", SimConfig.batch_size)))
    _check(cfg, path)
    return cfg


def _check(cfg: SimConfig, path: str) -> None:
    """Raise a ParamError for the first bad value of ``cfg`` (parameter names under ``path``); the blocks in a
    fixed order: timing, mission, drift, the latest onset, faults, batch size, domain, flyability."""
    _check_timing(cfg.timing, path)
    m = cfg.mission
    _check_mission(m, path)
    _check_drift(cfg.drift, f"{path}.drift")
    latest_onset = m.arm_idle_s + m.altitude_m[1] / m.takeoff_speed_ms + m.hover_settle_s + m.onset_s[1]
    if latest_onset >= m.max_duration_s:
        raise ParamError(f"{path}.mission.onset_s", f"the latest fault onset ({latest_onset:.2f} s after arming) "
                         f"is after the end of the flight (max_duration_s {m.max_duration_s} s)")
    _check_faults(cfg.faults, path)
    if cfg.batch_size < 1:
        raise ParamError(f"{path}.batch_size", "must be >= 1")
    _check_domain(cfg.domain, path)
    _check_flyability(cfg.flyability, f"{path}.flyability", 1.0 / cfg.timing.rate_loop_hz)


def _check_timing(t: Timing, path: str) -> None:
    """The loop rates (Hz): positive, each a whole multiple of the next (physics, rate loop, log)."""
    for name in ("physics_hz", "rate_loop_hz", "log_hz"):
        if getattr(t, name) <= 0:
            raise ParamError(f"{path}.timing.{name}", "must be > 0")
    for a, b in (("physics_hz", "rate_loop_hz"), ("rate_loop_hz", "log_hz")):
        ratio = getattr(t, a) / getattr(t, b)
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ParamError(f"{path}.timing.{a}", f"must be a whole multiple of {b}")


def _check_mission(m: Mission, path: str) -> None:
    """The mission block: weights, [low, high] ranges (s, m, m/s, deg, kg), speeds and stick ranges (all
    but the latest onset, checked after the drift block)."""
    if not m.weights or any(v < 0 for v in m.weights.values()) or sum(m.weights.values()) <= 0:
        raise ParamError(f"{path}.mission.weights", "needs non-negative weights with a positive sum")
    bad = set(m.weights) - set(MISSIONS)
    if bad:
        raise ParamError(f"{path}.mission.weights", f"unknown missions {sorted(bad)} (known: {', '.join(MISSIONS)})")
    bad = set(m.manoeuvre_weights) - set(MANOEUVRES)
    if bad or not m.manoeuvre_weights or any(v < 0 for v in m.manoeuvre_weights.values()) \
            or sum(m.manoeuvre_weights.values()) <= 0:
        raise ParamError(f"{path}.mission.manoeuvre_weights", f"needs non-negative weights with a positive sum of "
                         f"known manoeuvres ({', '.join(MANOEUVRES)}), got {dict(m.manoeuvre_weights)}")
    for name in ("altitude_m", "onset_s", "speed_ms", "leg_m", "yaw_rate_deg_s", "yaw_step_deg", "payload_kg",
                 "survey_speed_ms", "survey_line_m", "survey_spacing_m", "manoeuvre_gap_s", "log_start_s",
                 "position_mode_tau_s"):
        lo, hi = getattr(m, name)
        if lo > hi or lo < 0:
            raise ParamError(f"{path}.mission.{name}", f"must be [low, high] with 0 <= low <= high, got {[lo, hi]}")
    if m.altitude_m[0] <= 0:
        raise ParamError(f"{path}.mission.altitude_m", "must be above the ground (> 0 m)")
    if m.post_fault_s <= 0:
        raise ParamError(f"{path}.mission.post_fault_s", "must be > 0")
    if m.healthy_extra_s < 0:
        raise ParamError(f"{path}.mission.healthy_extra_s", f"must be >= 0 s, got {m.healthy_extra_s}")
    for name in ("takeoff_speed_ms", "acc_hor_ms2", "land_speed_ms"):
        if getattr(m, name) <= 0:
            raise ParamError(f"{path}.mission.{name}", "must be > 0")
    for name in ("survey_speed_ms", "survey_line_m", "survey_spacing_m"):
        if getattr(m, name)[0] <= 0:
            raise ParamError(f"{path}.mission.{name}", f"must be > 0, got {list(getattr(m, name))}")
    lo, hi = m.stick_amplitude
    if not 0.0 < lo <= hi <= 1.0:
        raise ParamError(f"{path}.mission.stick_amplitude", f"must be [low, high] within (0, 1], got {[lo, hi]}")
    if not 0.0 <= m.log_start_fraction <= 1.0:
        raise ParamError(f"{path}.mission.log_start_fraction", f"must be in [0, 1], got {m.log_start_fraction}")
    if m.pilot_level_per_s < 0:
        raise ParamError(f"{path}.mission.pilot_level_per_s", "must be >= 0")


def _check_faults(f: Faults, path: str) -> None:
    """The faults block: stop fraction and partial severity (remaining thrust fractions) within [0, 1)."""
    if not 0.0 <= f.stop_fraction <= 1.0:
        raise ParamError(f"{path}.faults.stop_fraction", "must be in [0, 1]")
    lo, hi = f.partial_severity
    if not (0.0 <= lo <= hi < 1.0):
        raise ParamError(f"{path}.faults.partial_severity", "must be [low, high] within [0, 1)")


def _check_domain(d: Domain, path: str) -> None:
    """The domain randomisation ranges: scales > 0, rotor spread, latencies (s), log noise (rad/s) and
    topic rate (Hz)."""
    for name in Domain.SCALES:
        lo, hi = getattr(d, name)
        if not 0.0 < lo <= hi:
            raise ParamError(f"{path}.domain.{name}", f"must be [low, high] with 0 < low <= high, got {[lo, hi]}")
    if not 0.0 <= d.rotor_spread < 1.0:
        raise ParamError(f"{path}.domain.rotor_spread", f"must be in [0, 1), got {d.rotor_spread}")
    for name in ("control_latency_s", "log_latency_s"):
        lo, hi = getattr(d, name)
        if not 0.0 <= lo <= hi <= 0.1:
            raise ParamError(f"{path}.domain.{name}", f"must be [low, high] within [0, 0.1] s, got {[lo, hi]}")
    lo, hi = d.log_noise_rad_s
    if not 0.0 <= lo <= hi <= 5.0:
        raise ParamError(f"{path}.domain.log_noise_rad_s", f"must be [low, high] within [0, 5] rad/s, got {[lo, hi]}")
    lo, hi = d.topic_rate_hz
    if not ((lo, hi) == (0.0, 0.0) or 1.0 <= lo <= hi):
        raise ParamError(f"{path}.domain.topic_rate_hz", f"must be [low, high] Hz with 1 <= low <= high, or [0, 0] "
                                                         f"(off), got {[lo, hi]}")


def _check_drift(d: Drift, path: str) -> None:
    for name, lo_min, hi_max in (("battery_sag", 0.0, 0.5), ("start_charge", 0.0, 1.0), ("rotor_wear", 0.0, 0.2),
                                 ("payload_event_kg", 0.0, 5.0), ("vibration_exponent", 0.0, 4.0)):
        lo, hi = getattr(d, name)
        if not lo_min <= lo <= hi <= hi_max:
            raise ParamError(f"{path}.{name}", f"must be [low, high] within [{lo_min}, {hi_max}], got {[lo, hi]}")
    for name in ("endurance_s", "rotor_wear_ramp_s"):
        lo, hi = getattr(d, name)
        if not 0.0 < lo <= hi:
            raise ParamError(f"{path}.{name}", f"must be [low, high] s with 0 < low <= high, got {[lo, hi]}")
    for name in ("payload_event_probability", "rotor_wear_probability"):
        if not 0.0 <= getattr(d, name) <= 1.0:
            raise ParamError(f"{path}.{name}", f"must be in [0, 1], got {getattr(d, name)}")


def _check_flyability(fl: Flyability, path: str, dt_s: float) -> None:
    if not any(fl.kick_rad_s) or max(abs(k) for k in fl.kick_rad_s) > 10.0:
        raise ParamError(f"{path}.kick_rad_s", f"needs a kick on at least one axis, each within +-10 rad/s, "
                                               f"got {list(fl.kick_rad_s)}")
    for name in ("early_s", "late_s"):
        lo, hi = getattr(fl, name)
        if not 0.0 <= lo or hi - lo < 2 * dt_s:
            raise ParamError(f"{path}.{name}", f"must be [start, end] s with 0 <= start and end - start >= two "
                                               f"rate-loop steps ({2 * dt_s:g} s), got {[lo, hi]}")
    if fl.early_s[1] > fl.late_s[0] or fl.late_s[1] > 10.0:
        raise ParamError(f"{path}.late_s", f"must start at or after early_s ends ({fl.early_s[1]} s) and end within "
                                           f"10 s, got {list(fl.late_s)}")
    if isinstance(fl.max_draws, bool) or not isinstance(fl.max_draws, int) or fl.max_draws < 1:
        raise ParamError(f"{path}.max_draws", f"must be a whole number >= 1, got {fl.max_draws!r}")
