"""Flight scenarios: what each simulated flight does (mission, fault, wind, payload) and the
time series it is driven by (setpoints, wind, gyro noise), all drawn from per-flight seeds.

Each flight draws from its own generators ``np.random.default_rng([seed, index, stream])``
(:func:`flight_rng`), so a flight is the same whichever batch it is simulated in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from scipy.signal import lfilter

from pipeline.common.errors import ParamError
from pipeline.sim.config import MISSIONS, SimConfig


@dataclass(frozen=True)
class FlightSpec:
    """One flight to simulate.

    fault_motor: 0 for a healthy flight, else the PX4 motor number (1..N).
    onset_s: fault onset, seconds since arming (for a healthy flight: where the fault would have
        been; the flight is ``mission.healthy_extra_s`` longer than a faulty one).
    severity: remaining thrust fraction of the faulty motor (0 = stopped, 1 = healthy).
    end_s: planned end (onset + post-fault duration); impact ends it earlier.
    domain_redraws: how many earlier draws of the flight's domain stream failed the flyability
        check (:mod:`pipeline.sim.flyability`); domain_ring_decay_per_s: the decay rate (1/s)
        the check measured on ``domain`` (NaN: not checked).
    """

    flight_id: str
    seed: int
    index: int
    mission: str
    fault_motor: int
    onset_s: float
    severity: float
    altitude_m: float
    payload_kg: float
    end_s: float
    mission_start_s: float
    domain: "DomainDraw" = None  # type: ignore[assignment]  # the nominal vehicle when None
    domain_redraws: int = 0
    # a measurement of ``domain`` (compared through it): left out of ==, as NaN never equals itself
    domain_ring_decay_per_s: float = field(default=float("nan"), compare=False)

    def __post_init__(self):
        if self.domain is None:
            object.__setattr__(self, "domain", DomainDraw())


@dataclass(frozen=True)
class DomainDraw:
    """One flight's draw of :class:`pipeline.sim.config.Domain` (the nominal vehicle by default).

    Scales are multipliers; inertia_scale (3,) per axis; rotor_scale (N,) each rotor's thrust
    factor (empty: all 1); latencies in whole rate-loop steps."""

    mass_scale: float = 1.0
    inertia_scale: tuple = (1.0, 1.0, 1.0)
    k_thrust_scale: float = 1.0
    k_moment_scale: float = 1.0
    motor_tau_scale: float = 1.0
    rotor_scale: tuple = ()
    gyro_noise_scale: float = 1.0
    gyro_bias_scale: float = 1.0
    gyro_cutoff_scale: float = 1.0
    rate_gain_scale: float = 1.0
    wind_scale: float = 1.0
    gust_scale: float = 1.0
    control_latency_steps: int = 0
    log_latency_steps: int = 0
    topic_rate_hz: float = 0.0          # 0: every log step fresh; else the topics' rate (Hz) ...
    topic_phase: tuple = (0.0, 0.0)     # ... and where in its period each topic (rate, setpoint) starts, [0, 1)
    log_noise_rad_s: float = 0.0        # white noise std on the logged rates (rad/s)

    def as_dict(self) -> dict:
        """Flat JSON-ready values for the manifest (``domain_<name>``)."""
        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, tuple):
                out.update({f"domain_{k}_{i}": float(x) for i, x in enumerate(v)})
            else:
                out[f"domain_{k}"] = v
        return out


def draw_domain(seed: int, index: int, n_motors: int, cfg: SimConfig) -> DomainDraw:
    """One flight's vehicle, sensors, controller and wind draw (its own random stream, 2, so the
    scenario and tracks of a flight do not change when randomisation is switched on or off): the
    first of :func:`domain_draws`."""
    return next(domain_draws(seed, index, n_motors, cfg))


def domain_draws(seed: int, index: int, n_motors: int, cfg: SimConfig) -> Iterator[DomainDraw]:
    """The successive draws of one flight's domain stream (2), without end: the first is the flight's
    draw, the flyability check takes the next one each time a draw fails."""
    rng = flight_rng(seed, index, 2)
    while True:
        yield _draw_domain(rng, n_motors, cfg)


def domain_is_on(cfg: SimConfig) -> bool:
    """True when ``cfg.domain`` is not every range off ([1, 1] scales, [0, 0] others): its draws can
    differ from the nominal vehicle."""
    return type(cfg.domain)() != cfg.domain


def _draw_domain(rng: np.random.Generator, n_motors: int, cfg: SimConfig) -> DomainDraw:
    d = cfg.domain
    u = lambda lohi: _u(rng, lohi)
    steps = lambda lohi: int(round(u(lohi) * cfg.timing.rate_loop_hz))
    return DomainDraw(
        mass_scale=u(d.mass_scale), inertia_scale=tuple(u(d.inertia_scale) for _ in range(3)),
        k_thrust_scale=u(d.k_thrust_scale), k_moment_scale=u(d.k_moment_scale), motor_tau_scale=u(d.motor_tau_scale),
        rotor_scale=tuple(u((1.0 - d.rotor_spread, 1.0 + d.rotor_spread)) for _ in range(n_motors))
        if d.rotor_spread > 0 else (),
        gyro_noise_scale=u(d.gyro_noise_scale), gyro_bias_scale=u(d.gyro_bias_scale),
        gyro_cutoff_scale=u(d.gyro_cutoff_scale), rate_gain_scale=u(d.rate_gain_scale),
        wind_scale=u(d.wind_scale), gust_scale=u(d.gust_scale),
        control_latency_steps=steps(d.control_latency_s), log_latency_steps=steps(d.log_latency_s),
        **_topic_rate(rng, d.topic_rate_hz),
        **({"log_noise_rad_s": _u(rng, d.log_noise_rad_s)} if tuple(d.log_noise_rad_s) != (0.0, 0.0) else {}))


def _topic_rate(rng: np.random.Generator, lohi) -> dict:
    """The topics' rate and phases (drawn last, so switching it on leaves the other draws alone)."""
    if tuple(lohi) == (0.0, 0.0):
        return {}
    return {"topic_rate_hz": _u(rng, lohi), "topic_phase": (float(rng.random()), float(rng.random()))}


@dataclass
class Tracks:
    """Per-flight inputs sampled at the rate-loop rate, length T = number of control steps.

    pos_sp_m (T, 3) NED, vel_ff_ms (T, 3), yaw_sp_rad (T,), yawrate_ff_rad_s (T,),
    wind_ms (T, 3) NED, gyro_noise_rad_s (T, 3) (white noise plus random walk), gyro_bias_rad_s (3,).
    Manual Stabilized / Acro flights also have ``sticks`` (T, 4) [roll, pitch, yaw, throttle], else
    None; Stabilized flights ``q_manual`` (T, 4) their stick attitude setpoint (PX4's ``q_yaw(yaw_sp)
    * q_tilt``); ``manoeuvres`` the manual plan (:class:`pipeline.sim.pilot.Manoeuvre` list). ``drift``:
    the slow changes (:class:`Drift`); ``land_s`` when the landing starts (NaN: no landing).
    """

    pos_sp_m: np.ndarray
    vel_ff_ms: np.ndarray
    yaw_sp_rad: np.ndarray
    yawrate_ff_rad_s: np.ndarray
    wind_ms: np.ndarray
    gyro_noise_rad_s: np.ndarray
    gyro_bias_rad_s: np.ndarray
    sticks: np.ndarray | None = None
    q_manual: np.ndarray | None = None
    manoeuvres: list = field(default_factory=list)
    drift: "Drift | None" = None
    land_s: float = float("nan")


@dataclass
class Drift:
    """One flight's slow changes, per rate-loop step (T,): ``thrust_factor`` (battery sag, 1 =
    full), ``mass_delta_kg`` (payload picked up > 0 or dropped < 0 after its time), ``rotor_wear``
    (T,) the thrust fraction the worn rotor has lost (None: no wear), on rotor ``wear_draw % N``
    (0-based); ``vibration_exponent`` of the logged noise's growth with thrust; ``row`` the
    manifest's values of the draws."""

    thrust_factor: np.ndarray
    mass_delta_kg: np.ndarray
    rotor_wear: np.ndarray | None
    wear_draw: int
    vibration_exponent: float
    row: dict

    def wear_motor(self, n_motors: int) -> int:
        """The worn rotor, 0-based."""
        return self.wear_draw % n_motors


def flight_rng(seed: int, index: int, stream: int) -> np.random.Generator:
    """The generator of one flight's stream (0: scenario draw, 1: tracks, 2: domain draws, the first
    and any the flyability check asks for, 3: logged-rate noise, 4: slow changes, 5: the manual
    plan and the Position mode lag, 6: the manoeuvres' sticks, 7: where the log starts)."""
    return np.random.default_rng([int(seed), int(index), int(stream)])


def _u(rng: np.random.Generator, lohi) -> float:
    lo, hi = lohi
    return float(lo + (hi - lo) * rng.random())


def draw_spec(seed: int, index: int, fault_motor: int, n_motors: int, cfg: SimConfig,
              severity: float | None = None, mission: str | None = None) -> FlightSpec:
    """Draw one flight's scenario. ``severity`` None draws it from ``cfg.faults``."""
    if not 0 <= fault_motor <= n_motors:
        raise ParamError("fault_motor", f"must be 0 (healthy) or a motor 1..{n_motors}, got {fault_motor}")
    if severity is not None and not 0.0 <= severity <= 1.0:
        raise ParamError("severity", f"remaining thrust fraction must be in [0, 1], got {severity}")
    rng = flight_rng(seed, index, 0)
    m = cfg.mission
    names = [k for k in MISSIONS if k in m.weights]
    w = np.array([m.weights[k] for k in names], dtype=float)
    drawn_mission = names[int(rng.choice(len(names), p=w / w.sum()))]
    mission = mission or drawn_mission
    if mission not in MISSIONS:
        raise ParamError("mission", f"unknown mission {mission!r} (known: {list(MISSIONS)})")
    altitude = _u(rng, m.altitude_m)
    payload = _u(rng, m.payload_kg)
    stop = rng.random() < cfg.faults.stop_fraction
    drawn_sev = 0.0 if stop else _u(rng, cfg.faults.partial_severity)
    onset_after = _u(rng, m.onset_s)
    if fault_motor == 0:
        sev = 1.0
    else:
        sev = drawn_sev if severity is None else float(severity)
    mission_start = m.arm_idle_s + altitude / m.takeoff_speed_ms + m.hover_settle_s
    onset = mission_start + onset_after
    return FlightSpec(
        flight_id=f"sim-{int(seed)}-{int(index)}", seed=int(seed), index=int(index), mission=mission,
        fault_motor=int(fault_motor), onset_s=float(onset), severity=float(sev), altitude_m=altitude,
        payload_kg=payload,
        end_s=float(min(onset + m.post_fault_s + (m.healthy_extra_s if fault_motor == 0 else 0.0), m.max_duration_s)),
        mission_start_s=float(mission_start), domain=draw_domain(seed, index, n_motors, cfg),
    )


def dataset_specs(seed: int, n_motors: int, cfg: SimConfig, flights_per_motor: int, healthy_flights: int,
                  severity: float | None = None) -> list[FlightSpec]:
    """The default dataset: ``healthy_flights`` healthy flights plus ``flights_per_motor`` for each
    motor, in a fixed order (healthy first, then motor 1, 2, ...)."""
    if flights_per_motor < 0 or healthy_flights < 0 or flights_per_motor + healthy_flights == 0:
        raise ParamError("simulate.flights_per_motor", "flights_per_motor and healthy_flights must be >= 0, not both 0")
    motors = [0] * healthy_flights + [i for i in range(1, n_motors + 1) for _ in range(flights_per_motor)]
    return [draw_spec(seed, n, fm, n_motors, cfg, severity) for n, fm in enumerate(motors)]


def mixed_specs(seed: int, n_motors: int, cfg: SimConfig, flights: int, fault_motor: int | None = None,
                severity: float | None = None) -> list[FlightSpec]:
    """``flights`` flights: all with ``fault_motor`` when given, else cycling healthy, 1, .., N."""
    if flights < 1:
        raise ParamError("flights", f"must be >= 1, got {flights}")
    if fault_motor is not None and not 0 <= fault_motor <= n_motors:
        raise ParamError("fault_motor", f"must be 0 (healthy) or a motor 1..{n_motors}, got {fault_motor}")
    motors = [fault_motor if fault_motor is not None else n % (n_motors + 1) for n in range(flights)]
    return [draw_spec(seed, n, fm, n_motors, cfg, severity) for n, fm in enumerate(motors)]


# --------------------------------------------------------------------------- time series


def _knot_series(t: np.ndarray, kt: np.ndarray, kv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear values at times t from knots (kt strictly increasing), and the slope."""
    vals = np.interp(t, kt, kv)
    slopes = np.diff(kv) / np.diff(kt)
    seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(slopes) - 1)
    slope = np.where((t >= kt[0]) & (t < kt[-1]), slopes[seg], 0.0)
    return vals, slope


def make_tracks(spec: FlightSpec, cfg: SimConfig, t_end_s: float) -> Tracks:
    """Setpoints, wind and gyro noise for one flight, sampled at the rate-loop rate up to t_end_s."""
    m = cfg.mission
    dom = spec.domain
    dt = 1.0 / cfg.timing.rate_loop_hz
    T = int(math.ceil(t_end_s / dt)) + 1
    t = np.arange(T) * dt
    # One generator (stream 1) for the whole flight, drawn from in this order: yaw0, the mission's
    # knots, the wind, the gyro; reordering the calls changes every flight.
    rng = flight_rng(spec.seed, spec.index, 1)
    yaw0 = float(rng.uniform(-math.pi, math.pi))
    pk_t, pk, yk_t, yk = _mission_knots(rng, spec, m, t_end_s, yaw0)
    pos, vel, yaw_sp, yawrate = _knot_tracks(t, pk_t, pk, yk_t, yk)
    sticks, plan = None, []
    if spec.mission.startswith("manual_"):
        sticks, plan = _manual(spec, cfg, t, dt, pos, vel, yaw_sp, yawrate, yaw0)
    land_s = float("nan")
    if m.land_at_end and spec.fault_motor == 0:
        land_s = _land(spec, m, t, pos, vel, yaw_sp, yawrate, sticks)
    wind = _wind_track(rng, spec, cfg, t, dt, t_end_s)
    noise, bias = _gyro_tracks(rng, cfg, dom, T, dt)
    return Tracks(pos, vel, yaw_sp, yawrate, wind, noise, bias,
                  sticks=sticks, q_manual=_stabilized_track(spec, sticks, yaw_sp), manoeuvres=plan,
                  drift=make_drift(spec, cfg, t), land_s=land_s)


def _mission_knots(rng: np.random.Generator, spec: FlightSpec, m, t_end_s: float,
                   yaw0: float) -> tuple[list, list, list, list]:
    """The mission's position knots (times s, NED points m) and yaw knots (times s, rad): on the
    ground, climb, hold, then the mission's legs / lines / turns up to t_end_s + 1 s, each list
    closed with a hold of its last value. Waypoints and yaw turns draw from ``rng`` (stream 1),
    the survey from its own stream 5."""
    h = spec.altitude_m
    t_climb_end = m.arm_idle_s + h / m.takeoff_speed_ms
    # Position knots: on the ground, climb, then hold; waypoints add legs.
    pk_t = [0.0, m.arm_idle_s, t_climb_end, spec.mission_start_s]
    pk = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, -h), (0.0, 0.0, -h)]
    yk_t = [0.0, spec.mission_start_s]
    yk = [yaw0, yaw0]
    horizon = t_end_s + 1.0
    if spec.mission == "waypoints":
        _waypoint_knots(rng, m, spec.mission_start_s, horizon, yaw0, h, pk_t, pk, yk_t, yk)
    elif spec.mission == "survey":
        _survey_knots(flight_rng(spec.seed, spec.index, 5), m, spec.mission_start_s, horizon, yaw0, h,
                      pk_t, pk, yk_t, yk)
    elif spec.mission == "yaw_turns":
        _yaw_turn_knots(rng, m, spec.mission_start_s, horizon, yaw0, yk_t, yk)
    pk_t.append(max(horizon, pk_t[-1] + 1.0))
    pk.append(pk[-1])
    yk_t.append(max(horizon, yk_t[-1] + 1.0))
    yk.append(yk[-1])
    return pk_t, pk, yk_t, yk


def _waypoint_knots(rng: np.random.Generator, m, t0: float, horizon: float, yaw0: float, h: float, pk_t: list,
                    pk: list, yk_t: list, yk: list) -> None:
    """Waypoint legs from the take-off point until ``horizon`` (s): turn to a drawn heading at a drawn
    yaw rate, fly a drawn length (m) at a drawn speed (m/s), hold 1 s. Appends to the knot lists in
    place."""
    tt, (x, y), yaw = t0, (0.0, 0.0), yaw0
    while tt < horizon:
        heading = float(rng.uniform(-math.pi, math.pi))
        length, speed = _u(rng, m.leg_m), _u(rng, m.speed_ms)
        yaw_rate = math.radians(_u(rng, m.yaw_rate_deg_s))
        dyaw = (heading - yaw + math.pi) % (2 * math.pi) - math.pi
        t_turn = abs(dyaw) / yaw_rate
        yaw = yaw + dyaw
        yk_t.append(tt + t_turn)
        yk.append(yaw)
        x2, y2 = x + length * math.cos(heading), y + length * math.sin(heading)
        pk_t += [tt + t_turn, tt + t_turn + length / speed, tt + t_turn + length / speed + 1.0]
        pk += [(x, y, -h), (x2, y2, -h), (x2, y2, -h)]
        tt = pk_t[-1]
        yk_t.append(tt)
        yk.append(yaw)
        x, y = x2, y2


def _yaw_turn_knots(rng: np.random.Generator, m, t0: float, horizon: float, yaw0: float, yk_t: list,
                    yk: list) -> None:
    """Yaw turns in place until ``horizon`` (s): steps of a drawn size and sign at a drawn yaw rate,
    each held 1 s. Appends to the yaw knot lists in place."""
    tt, yaw = t0, yaw0
    while tt < horizon:
        step = math.radians(_u(rng, m.yaw_step_deg)) * (1 if rng.random() < 0.5 else -1)
        rate = math.radians(_u(rng, m.yaw_rate_deg_s))
        yaw += step
        yk_t += [tt + abs(step) / rate, tt + abs(step) / rate + 1.0]
        yk += [yaw, yaw]
        tt = yk_t[-1]


def _knot_tracks(t: np.ndarray, pk_t: list, pk: list, yk_t: list,
                 yk: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The knots sampled at times t (T,): position (T, 3) m and velocity (T, 3) m/s, yaw (T,) rad
    and yaw rate (T,) rad/s."""
    T = len(t)
    kt, kp = np.asarray(pk_t), np.asarray(pk)
    # Knot times may repeat (zero-length turns): nudge to keep them increasing.
    kt = kt + np.arange(len(kt)) * 1e-9
    pos = np.empty((T, 3))
    vel = np.empty((T, 3))
    for a in range(3):
        pos[:, a], vel[:, a] = _knot_series(t, kt, kp[:, a])
    ykt = np.asarray(yk_t) + np.arange(len(yk_t)) * 1e-9
    yaw_sp, yawrate = _knot_series(t, ykt, np.asarray(yk))
    return pos, vel, yaw_sp, yawrate


def _wind_track(rng: np.random.Generator, spec: FlightSpec, cfg: SimConfig, t: np.ndarray, dt: float,
                t_end_s: float) -> np.ndarray:
    """The wind (T, 3) m/s NED at times t: the domain-scaled mean and turbulence plus the scaled gust."""
    wc, dom = cfg.wind, spec.domain
    T = len(t)
    # Wind: mean + Gauss-Markov turbulence + one (1 - cos) gust, NED, horizontal mean.
    w_speed = _u(rng, (0.0, wc.mean_max_ms))
    w_dir = float(rng.uniform(-math.pi, math.pi))
    mean = np.array([w_speed * math.cos(w_dir), w_speed * math.sin(w_dir), 0.0])
    a = math.exp(-dt / wc.turbulence_tau_s) if wc.turbulence_tau_s > 0 else 0.0
    drive = rng.standard_normal((T, 3)) * wc.turbulence_std_ms * math.sqrt(max(1.0 - a * a, 0.0))
    state0 = rng.standard_normal(3) * wc.turbulence_std_ms
    # First-order recursion turb[k] = a * turb[k-1] + drive[k], started from state0.
    turb = lfilter([1.0], [1.0, -a], drive, axis=0, zi=(a * state0)[None, :])[0]
    turb[:, 2] *= 0.3  # vertical turbulence weaker than horizontal
    gust = np.zeros((T, 3))
    has_gust = rng.random() < wc.gust_probability
    g_peak = _u(rng, (0.0, wc.gust_max_ms))
    g_dur = _u(rng, wc.gust_duration_s)
    g_start = float(rng.uniform(spec.mission_start_s, max(spec.mission_start_s, t_end_s)))
    g_dir = float(rng.uniform(-math.pi, math.pi))
    if has_gust and g_peak > 0:
        phase = (t - g_start) / g_dur
        inside = (phase >= 0) & (phase <= 1)
        mag = np.where(inside, 0.5 * g_peak * (1 - np.cos(2 * math.pi * phase)), 0.0)
        gust[:, 0], gust[:, 1] = mag * math.cos(g_dir), mag * math.sin(g_dir)
    return dom.wind_scale * (mean[None, :] + turb) + dom.gust_scale * gust


def _gyro_tracks(rng: np.random.Generator, cfg: SimConfig, dom: DomainDraw, T: int,
                 dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The gyro's noise (T, 3) rad/s (white noise plus random walk, domain-scaled) and turn-on bias
    (3,) rad/s (domain-scaled)."""
    sc = cfg.sensors
    # Gyro: turn-on bias, white noise at the sample rate, random walk.
    bias = rng.uniform(-sc.gyro_bias_max_rad_s, sc.gyro_bias_max_rad_s, 3) * dom.gyro_bias_scale
    white = rng.standard_normal((T, 3)) * sc.gyro_noise_density * math.sqrt(cfg.timing.rate_loop_hz)
    walk = np.cumsum(rng.standard_normal((T, 3)) * sc.gyro_random_walk * math.sqrt(dt), axis=0)
    return (white + walk) * dom.gyro_noise_scale, bias


def _stabilized_track(spec: FlightSpec, sticks: np.ndarray | None, yaw_sp: np.ndarray) -> np.ndarray | None:
    """A Stabilized flight's attitude setpoint (T, 4) from its sticks and yaw track (the whole
    flight at once; the loop reads row k), else None."""
    if spec.mission != "manual_stabilized" or sticks is None:
        return None
    from pipeline.sim import manual_modes as M
    from pipeline.sim import pilot

    return pilot.stabilized_attitude(sticks, yaw_sp, M.DEFAULT_PARAMS)


def _land(spec: FlightSpec, m, t: np.ndarray, pos: np.ndarray, vel: np.ndarray, yaw_sp: np.ndarray,
          yawrate: np.ndarray, sticks: np.ndarray | None) -> float:
    """End the flight with a landing (in place): from the landing time on, hold the horizontal
    position and the heading, centre the sticks, and descend at ``land_speed_ms`` to below the ground
    so the touchdown ends the flight before ``spec.end_s``. Returns the landing time (s)."""
    t_land = spec.end_s
    for _ in range(3):                           # the descent's length depends on the height then
        i = min(int(np.searchsorted(t, t_land)), len(t) - 1)
        t_land = max(spec.end_s - (-pos[i, 2]) / m.land_speed_ms - 2.0, spec.mission_start_s)
    i = min(int(np.searchsorted(t, t_land)), len(t) - 1)
    # brake to a stop at MPC_ACC_HOR (an exponential decay from the speed of the track then)
    v0 = vel[i, :2].copy()
    tau = max(float(np.linalg.norm(v0)) / m.acc_hor_ms2, 1e-3)
    decay = np.exp(-(t[i:] - t[i]) / tau)
    pos[i:, :2] = pos[i, :2] + v0 * tau * (1.0 - decay)[:, None]
    vel[i:, :2] = v0 * decay[:, None]
    z = np.minimum(pos[i, 2] + m.land_speed_ms * (t[i:] - t[i]), 0.5)
    pos[i:, 2] = z
    vel[i:, 2] = np.where(z < 0.5, m.land_speed_ms, 0.0)
    yaw_sp[i:], yawrate[i:] = yaw_sp[i], 0.0
    if sticks is not None:
        sticks[i:] = 0.0
    return float(t[i])


def _survey_knots(rng, m, t0: float, horizon: float, yaw0: float, h: float, pk_t: list, pk: list, yk_t: list,
                  yk: list) -> None:
    """A lawn-mower survey from the take-off point: lines of a drawn length, spacing and speed, the
    heading along each line (turns at the drawn yaw rate between lines), the speed ramped up and
    down at ``acc_hor_ms2`` (the ramp sampled every 0.25 s, so the knots' linear pieces follow it).
    Appends to the knot lists in place."""
    v = _u(rng, m.survey_speed_ms)
    line, spacing = _u(rng, m.survey_line_m), _u(rng, m.survey_spacing_m)
    heading = float(rng.uniform(-math.pi, math.pi))
    side = 1.0 if rng.random() < 0.5 else -1.0
    yaw_rate = math.radians(_u(rng, m.yaw_rate_deg_s))
    tt, (x, y), yaw, i = t0, (0.0, 0.0), yaw0, 0
    while tt < horizon:
        # a line (even i: along the heading, odd: back), then a step sideways of the spacing
        for length, direction in ((line, heading + (math.pi if i % 2 else 0.0)), (spacing, heading + side * math.pi / 2)):
            dyaw = (direction - yaw + math.pi) % (2 * math.pi) - math.pi
            yaw += dyaw
            tt += abs(dyaw) / yaw_rate
            yk_t.append(tt)
            yk.append(yaw)
            pk_t.append(tt)
            pk.append((x, y, -h))
            c, sn = math.cos(direction), math.sin(direction)
            for ts, d in _ramp(length, v, m.acc_hor_ms2):
                pk_t.append(tt + ts)
                pk.append((x + d * c, y + d * sn, -h))
            tt = pk_t[-1] + 0.5
            x, y = x + length * c, y + length * sn
            pk_t.append(tt)
            pk.append((x, y, -h))
            yk_t.append(tt)
            yk.append(yaw)
        i += 1


def _ramp(length: float, v: float, acc: float, step_s: float = 0.25) -> list[tuple[float, float]]:
    """(time s, distance m) samples of a trapezoidal speed profile over ``length`` at cruise speed
    ``v`` and acceleration ``acc`` (triangular when the line is too short to reach ``v``)."""
    t_acc = min(v / acc, math.sqrt(length / acc))
    v_top = acc * t_acc
    d_acc = 0.5 * acc * t_acc ** 2
    t_cruise = max(length - 2 * d_acc, 0.0) / v_top
    total = 2 * t_acc + t_cruise
    out = []
    for ts in list(np.arange(step_s, total, step_s)) + [total]:
        if ts <= t_acc:
            d = 0.5 * acc * ts ** 2
        elif ts <= t_acc + t_cruise:
            d = d_acc + v_top * (ts - t_acc)
        else:
            r = total - ts
            d = length - 0.5 * acc * r ** 2
        out.append((float(ts), float(d)))
    return out


def _manual(spec: FlightSpec, cfg: SimConfig, t: np.ndarray, dt: float, pos: np.ndarray, vel: np.ndarray,
            yaw_sp: np.ndarray, yawrate: np.ndarray, yaw0: float):
    """A manual flight's tracks from the mission start on (in place on pos, vel, yaw_sp, yawrate):
    the plan and sticks (:mod:`pipeline.sim.pilot`); Position mode writes its setpoints, Stabilized
    and Acro keep the altitude track and return the sticks the loop turns into attitude / rates."""
    from pipeline.sim import manual_modes as M
    from pipeline.sim import pilot

    m = cfg.mission
    rng = flight_rng(spec.seed, spec.index, 5)
    tau = _u(rng, m.position_mode_tau_s)
    plan = pilot.schedule(rng, spec.mission_start_s, spec.end_s, m)
    sticks = pilot.stick_track(plan, t, flight_rng(spec.seed, spec.index, 6))
    params = M.DEFAULT_PARAMS
    i0 = int(np.searchsorted(t, spec.mission_start_s))
    acro = spec.mission == "manual_acro"
    ys, yr = pilot.yaw_track(sticks[i0:], dt, yaw0, params, acro=acro)
    yaw_sp[i0:], yawrate[i0:] = ys, yr
    if spec.mission == "manual_position":
        p, v = pilot.position_tracks(sticks[i0:], dt, pos[i0].copy(), ys, tau, spec.altitude_m, params)
        pos[i0:], vel[i0:] = p, v
        return None, plan
    # Stabilized / Acro: the pilot's throttle holds the altitude track (climbs and descents on it)
    p, v = pilot.position_tracks(sticks[i0:] * np.array([0.0, 0.0, 0.0, 1.0]), dt, pos[i0].copy(), ys, tau,
                                 spec.altitude_m, params)
    pos[i0:, 2], vel[i0:, 2] = p[:, 2], v[:, 2]
    return sticks, plan


def make_drift(spec: FlightSpec, cfg: SimConfig, t: np.ndarray) -> Drift | None:
    """The flight's slow changes (stream 4), or None when ``cfg.drift`` draws none."""
    d = cfg.drift
    if type(d)() == d:
        return None
    rng = flight_rng(spec.seed, spec.index, 4)
    sag, charge0, endurance = _u(rng, d.battery_sag), _u(rng, d.start_charge), _u(rng, d.endurance_s)
    charge = np.maximum(charge0 - t / endurance, 0.0)
    thrust_factor = 1.0 - sag * (1.0 - charge)
    has_payload = rng.random() < d.payload_event_probability
    kg = _u(rng, d.payload_event_kg) * (1.0 if rng.random() < 0.5 else -1.0)
    t_pay = float(rng.uniform(spec.mission_start_s, max(spec.mission_start_s, spec.end_s)))
    mass_delta = np.where(t >= t_pay, kg, 0.0) if has_payload else np.zeros_like(t)
    has_wear = rng.random() < d.rotor_wear_probability
    motor = int(rng.integers(0, 720720))     # any motor count divides it evenly enough (lcm of 1..16)
    wear = _u(rng, d.rotor_wear)
    t_wear = float(rng.uniform(spec.mission_start_s, max(spec.mission_start_s, spec.end_s)))
    ramp = _u(rng, d.rotor_wear_ramp_s)
    vib = _u(rng, d.vibration_exponent)
    row = {"drift_battery_sag": round(sag, 6), "drift_start_charge": round(charge0, 6),
           "drift_endurance_s": round(endurance, 3),
           "drift_payload_kg": round(kg, 6) if has_payload else 0.0,
           "drift_payload_s": round(t_pay, 6) if has_payload else float("nan"),
           "drift_rotor_wear": round(wear, 6) if has_wear else 0.0,
           "drift_rotor_wear_s": round(t_wear, 6) if has_wear else float("nan"),
           "drift_vibration_exponent": round(vib, 6)}
    return Drift(thrust_factor, mass_delta, np.clip((t - t_wear) / ramp, 0.0, 1.0) * wear if has_wear else None,
                 motor, vib, row)
