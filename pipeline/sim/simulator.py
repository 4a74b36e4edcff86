"""The flight simulator: runs batches of flights as arrays and returns their 50 Hz logs.

Loop per rate-loop step (default 250 Hz): gyro sample (true rate + turn-on bias + noise),
low-pass -> position/velocity -> attitude -> rate -> allocation -> motor commands -> fault ->
``physics_hz / rate_loop_hz`` physics sub-steps. The logged rate is the filtered gyro rate (as
PX4's vehicle_angular_velocity), the logged setpoint the attitude loop's output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import partial
from typing import Iterable, Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.common.parallel import ParallelConfig, map_tasks
from pipeline.sim import pilot
from pipeline.sim import quaternion as Q
from pipeline.sim.airframes import Airframe
from pipeline.sim.config import ControlGains, SimConfig
from pipeline.sim.control import ControllerState, Px4LikeController
from pipeline.sim.dynamics import BodyState, Physics
from pipeline.sim.manual_modes import DEFAULT_PARAMS
from pipeline.sim.response_hooks import BatchStart
from pipeline.sim.scenario import FlightSpec, flight_rng, make_tracks

RATE_COLUMNS = ("roll_rate", "pitch_rate", "yaw_rate")
SP_COLUMNS = ("roll_rate_sp", "pitch_rate_sp", "yaw_rate_sp")
TABLE_COLUMNS = ("t",) + RATE_COLUMNS + SP_COLUMNS + ("label",)


@dataclass
class FlightResult:
    """One simulated flight, sampled at the log rate (T rows).

    t_s (T,) seconds since arming; rates_rad_s and rates_sp_rad_s (T, 3) float32, FRD;
    label (T,) int8 (0 healthy, i = motor i failed at or before t). Diagnostics (not in the
    flight table): pos_m (T, 3) NED, vel_ms (T, 3), euler_rad (T, 3) roll/pitch/yaw,
    rotor_w_rad_s (T, N), u (T, N) motor commands, pos_sp_m (T, 3) position setpoint,
    on_ground (T,).
    """

    spec: FlightSpec
    airframe: str
    n_motors: int
    t_s: np.ndarray
    rates_rad_s: np.ndarray
    rates_sp_rad_s: np.ndarray
    label: np.ndarray
    pos_m: np.ndarray
    vel_ms: np.ndarray
    euler_rad: np.ndarray
    rotor_w_rad_s: np.ndarray
    u: np.ndarray
    pos_sp_m: np.ndarray
    on_ground: np.ndarray
    end_reason: str
    end_s: float
    liftoff_s: float
    extra: dict = field(default_factory=dict)
    response: dict | None = None   # the fault-tolerant response's record (LoopResponse.result), None when off

    def frame(self) -> pd.DataFrame:
        """The flight's rows in the flight-table columns (without flight_id)."""
        df = pd.DataFrame({"t": self.t_s.astype(np.float64)})
        for i, c in enumerate(RATE_COLUMNS):
            df[c] = self.rates_rad_s[:, i].astype(np.float32)
        for i, c in enumerate(SP_COLUMNS):
            df[c] = self.rates_sp_rad_s[:, i].astype(np.float32)
        df["label"] = self.label.astype(np.int8)
        return df

    def manifest_row(self) -> dict:
        s = self.spec
        healthy = s.fault_motor == 0
        return {
            "flight_id": s.flight_id,
            "source": "sim",
            "airframe": self.airframe,
            "n_motors": self.n_motors,
            "fault_motor": s.fault_motor,
            "fault_onset_s": float("nan") if healthy else round(s.onset_s, 6),
            "fault_severity": float("nan") if healthy else s.severity,
            "split": "",
            "seed": s.seed,
            "mission": s.mission,
            "duration_s": round(float(self.t_s[-1]), 6) if len(self.t_s) else 0.0,
            "end_reason": self.end_reason,
            "liftoff_s": round(self.liftoff_s, 6) if np.isfinite(self.liftoff_s) else float("nan"),
            "altitude_m": round(s.altitude_m, 6),
            "payload_kg": round(s.payload_kg, 6),
            **({} if s.domain == type(s.domain)() else {                     # the randomised draw
                **s.domain.as_dict(), "domain_redraws": s.domain_redraws,
                "domain_ring_decay_per_s": round(s.domain_ring_decay_per_s, 6)}),
            **self.extra,
        }


def simulate_flights(specs: Sequence[FlightSpec], airframe: Airframe, cfg: SimConfig,
                     progress: bool | None = None, parallel: ParallelConfig | None = None,
                     batch_sizes: Sequence[int] | None = None,
                     track_cfgs: Sequence[SimConfig] | None = None) -> list[FlightResult]:
    """Simulate the flights in batches of ``cfg.batch_size`` (or of ``batch_sizes``, consecutive
    flights each, summing to ``len(specs)``); results in the order of ``specs``.

    Each batch (its flights integrated together as arrays) is one task, run where ``parallel``
    says (None: here, one after the other). The batches do not depend on ``parallel``, so
    neither do the results. ``progress`` None shows a tqdm bar only on a terminal; tasks in
    worker processes show none. ``track_cfgs[j]`` (default ``cfg``) makes flight j's tracks (its
    mission, wind, gyro noise and slow changes), so flights of different missions share a batch;
    the loop's settings (timing, control, sensors, arming, the pilot's levelling, the log's start)
    are ``cfg``'s.
    """
    if batch_sizes is None:
        batch_sizes = [min(cfg.batch_size, len(specs) - i) for i in range(0, len(specs), cfg.batch_size)]
    if sum(batch_sizes) != len(specs) or any(int(n) < 1 for n in batch_sizes):
        raise ValueError(f"batch_sizes {list(batch_sizes)} must be >= 1 each and sum to {len(specs)} flights")
    if track_cfgs is not None and len(track_cfgs) != len(specs):
        raise ValueError(f"{len(track_cfgs)} track settings for {len(specs)} flights")
    starts = np.cumsum([0] + [int(n) for n in batch_sizes])
    batches = [(list(specs[a:b]), None if track_cfgs is None else list(track_cfgs[a:b]), None)
               for a, b in zip(starts[:-1], starts[1:])]
    here = parallel is None or parallel.runs_here(len(batches))
    task = partial(_simulate_batch, af=airframe, cfg=cfg, progress=progress if here else False)
    return [r for batch in map_tasks(task, batches, parallel) for r in batch]


def simulate_responses(specs: Sequence[FlightSpec], responses: Sequence, airframe: Airframe, cfg: SimConfig,
                       closed_loop, parallel: ParallelConfig | None = None, batches: int = 1,
                       keep_samples: bool = False, track_cfgs: Sequence[SimConfig] | None = None) -> list[FlightResult]:
    """:func:`simulate_flights` with a fault-tolerant response on (``closed_loop``, a
    :class:`pipeline.sim.response_hooks.ResponseFactory`): flight j flies ``responses[j]`` (what that
    factory reads; opaque to the simulator) under the batch-wide ``closed_loop`` settings. The flights
    run in ``batches`` batches of consecutive flights (two flights or more each, so that no flight's
    numbers depend on the split); results in the order of ``specs``, each with its ``response``.
    ``track_cfgs[j]`` (default ``cfg``) makes flight j's tracks (its mission, wind, gyro noise and slow
    changes, as drawn for its scenario); the loop's settings (timing, control, sensors) are ``cfg``'s."""
    if len(responses) != len(specs):
        raise ValueError(f"{len(responses)} responses for {len(specs)} flights")
    track_cfgs = list(track_cfgs) if track_cfgs is not None else [cfg] * len(specs)
    if len(track_cfgs) != len(specs):
        raise ValueError(f"{len(track_cfgs)} track settings for {len(specs)} flights")
    n = len(specs)
    k = max(1, min(int(batches), n // 2))
    sizes = [n // k + (1 if i < n % k else 0) for i in range(k)]
    starts = np.cumsum([0] + sizes)
    items = [(list(specs[a:b]), track_cfgs[a:b], list(responses[a:b])) for a, b in zip(starts[:-1], starts[1:])]
    task = partial(_simulate_batch, af=airframe, cfg=cfg, progress=False, closed_loop=closed_loop,
                   keep_samples=keep_samples)
    return [r for batch in map_tasks(task, items, parallel) for r in batch]


def apply_domain(phys: Physics, ctrl: Px4LikeController, dom: list, af: Airframe, cfg: SimConfig, dt_c: float) -> None:
    """Apply each flight's :class:`DomainDraw` to the batch's physics and controller arrays (the
    vehicle and the rate loop; latencies, wind and log quirks are applied where they act)."""
    import math as _m

    phys.J = phys.J * np.array([d.inertia_scale for d in dom])
    phys.kT = phys.kT * np.array([d.k_thrust_scale for d in dom])
    phys.kM = phys.kM * np.array([d.k_moment_scale for d in dom])
    if any(d.rotor_scale for d in dom):
        phys.rotor_gain = np.array([d.rotor_scale or (1.0,) * af.n_motors for d in dom])
    tau = np.array([d.motor_tau_scale for d in dom])
    phys.a_up = 1.0 - np.exp(-phys.dt / (af.tau_up_s * tau))
    phys.a_down = 1.0 - np.exp(-phys.dt / (af.tau_down_s * tau))
    cut = np.array([d.gyro_cutoff_scale for d in dom]) * cfg.sensors.gyro_cutoff_hz
    rc = 1.0 / (2.0 * _m.pi * cut)
    ctrl.alpha_gyro = (dt_c / (dt_c + rc))[:, None]
    ctrl.rate_gain = np.array([d.rate_gain_scale for d in dom])[:, None]


_DONE_MARGIN_S = 1e-6
"""A flight leaves the batch's arrays at the first rate-loop step more than this after its planned
end (s): it is frozen from its end on and its log rows after it are not kept (they are cut at the
end + 1e-9 s), so nothing of it is computed any more."""


def _simulate_batch(item: tuple, af: Airframe, cfg: SimConfig, progress: bool | None, closed_loop=None,
                    keep_samples: bool = False) -> list[FlightResult]:
    """The flights of one batch integrated together; results in the order of the specs. ``item``:
    the specs, their track settings (None: ``cfg``) and their responses (None: no response; else
    with ``closed_loop`` and ``keep_samples`` as :func:`_integrate_batch` takes them).

    The batch runs longest flight first, so that the flights still flying are always the first
    ones: each flight's rows leave every per-flight array (as views of its first rows) once it has
    ended (down to two rows), and a batch of flights of different lengths costs less per step as
    it goes. In a batch of two flights or more a flight's numbers do not depend on the others
    (every operation is per flight; a single row takes another numpy path), so neither the order
    nor the shrinking changes them."""
    specs, track_cfgs, responses = item
    order = sorted(range(len(specs)), key=lambda b: (-specs[b].end_s, b))
    in_order = lambda xs: None if xs is None else [xs[b] for b in order]
    res = _integrate_batch(in_order(specs), af, cfg, progress, in_order(responses), closed_loop, keep_samples,
                           in_order(track_cfgs))
    out: list = [None] * len(specs)
    for b, r in zip(order, res):
        out[b] = r
    return out


def _integrate_batch(specs: list[FlightSpec], af: Airframe, cfg: SimConfig,
                     progress: bool | None, responses: Sequence | None = None, closed_loop=None,
                     keep_samples: bool = False, track_cfgs: Sequence[SimConfig] | None = None) -> list[FlightResult]:
    """:func:`_simulate_batch` on ``specs`` sorted by planned end, longest first.

    ``responses`` (one per flight, opaque here) with ``closed_loop`` (a
    :class:`pipeline.sim.response_hooks.ResponseFactory`) switch a fault-tolerant response on: the
    loop calls the :class:`pipeline.sim.response_hooks.LoopResponse` hooks it begins, and each
    result's ``response`` records what it returns (with ``keep_samples`` also the samples it was fed).
    Without them nothing of it runs."""
    batch = _start_batch(specs, af, cfg, track_cfgs)
    plan, state, log = batch.plan, batch.state, batch.log
    resp = None
    if responses is not None:
        resp = closed_loop.begin(BatchStart(specs, list(responses), af, state.ctrl, batch.drifts, plan.n_log,
                                            cfg.timing.log_hz, cfg.mission.log_start_fraction, keep_samples))
    steps = tqdm(range(plan.n_ctrl), desc=f"simulate {len(specs)} flights", unit="step",
                 disable=None if progress is None else not progress, leave=False)
    live_until, n_min = plan.live_until, plan.n_min
    for k in steps:
        t = k * plan.dt_c
        if state.n > n_min and t > live_until[state.n - 1]:           # one flight or more has ended
            state.keep_first(max(int(np.searchsorted(-live_until, -t, side="right")), n_min))  # t <= live_until
        _step(k, t, state, plan, log, resp)
    return [_flight_result(b, s, batch, af, cfg, resp) for b, s in enumerate(specs)]


@dataclass(frozen=True)
class _LoopPlan:
    """What stays fixed through a batch's loop: the rate-loop step ``dt_c`` (s), ``n_ctrl`` steps,
    ``n_sub`` physics sub-steps per step, a log row every ``log_every`` steps (``n_log`` rows),
    ``hist_len`` rows of latency history, the idle thrust until ``idle_until`` (s),
    no motor failed before ``first_onset`` (s); each flight (B,) in the loop while t <= ``live_until``
    (s, not increasing), never fewer than ``n_min`` flights; the controller's gains ``control``."""

    dt_c: float
    n_ctrl: int
    n_sub: int
    log_every: int
    n_log: int
    hist_len: int
    idle_until: float
    first_onset: float
    live_until: np.ndarray
    n_min: int
    control: ControlGains


@dataclass
class _BatchLog:
    """The whole batch's log: ``rows`` name -> (n_log, B, d) (rate, rate_sp, pos, pos_sp, vel, euler,
    w, u), ``on_ground`` (n_log, B) bool, and each flight's impact and lift-off times (B,) s (inf:
    none)."""

    rows: dict
    on_ground: np.ndarray
    impact_s: np.ndarray
    liftoff_s: np.ndarray


_FLIGHT_AXIS_1 = {"flight_axis": 1}


@dataclass
class _BatchState:
    """Everything of the loop that is per flight, for the first n flights still flying (the others
    have ended): their setpoint series (:class:`_Blocks`), gyro turn-on bias (n, 3) rad/s, the
    latency histories of motor speed commands (hist_len, n, N) rad/s and filtered rates (hist_len,
    n, 3) rad/s, their column indices ``cols`` (n,), control and log latencies (n,) in rate-loop steps,
    the controller's state and the body's, the filtered rate ``rate_f`` (n, 3) rad/s, fault onsets
    and planned ends (n,) s, failed motors (n,) (0: none) and fault gains (n, N), the physics and
    the controller (their per-flight constants), the slow changes and manual pilots (None: none), and
    views of the batch's log: ``log`` name -> (n_log, n, d), ``log_ground`` (n_log, n), impact and
    lift-off times (n,) s."""

    setpoints: _Blocks
    bias: np.ndarray
    w_hist: np.ndarray = field(metadata=_FLIGHT_AXIS_1)
    r_hist: np.ndarray = field(metadata=_FLIGHT_AXIS_1)
    cols: np.ndarray
    delay_c: np.ndarray
    delay_l: np.ndarray
    st: ControllerState
    body: BodyState
    rate_f: np.ndarray
    onset: np.ndarray
    end: np.ndarray
    fm: np.ndarray
    fault_gain: np.ndarray
    phys: Physics
    ctrl: Px4LikeController
    drift: _BatchDrift | None
    manual: _BatchManual | None
    log: dict = field(metadata=_FLIGHT_AXIS_1)
    log_ground: np.ndarray = field(metadata=_FLIGHT_AXIS_1)
    impact_s: np.ndarray
    liftoff_s: np.ndarray

    @property
    def n(self) -> int:
        """The flights still in the loop."""
        return len(self.cols)

    def keep_first(self, n: int) -> None:
        """Keep the first n flights of every field: arrays (and dicts of arrays) as views of their
        first n rows along the field's flight axis (``metadata["flight_axis"]``, default 0), objects
        through their own ``keep_first`` (those that keep them in place return None)."""
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            cut = (slice(None),) * f.metadata.get("flight_axis", 0) + (slice(n),)
            if isinstance(value, np.ndarray):
                kept = value[cut]
            elif isinstance(value, dict):
                kept = {key: v[cut] for key, v in value.items()}
            elif hasattr(value, "keep_first"):
                kept = value.keep_first(n)
            else:
                raise TypeError(f"_BatchState.{f.name}: {type(value).__name__} has no first rows to keep")
            if kept is not None:
                setattr(self, f.name, kept)


@dataclass
class _Batch:
    """A batch ready to fly: its loop's plan, its state, its log, and what the results read after
    the loop (each flight's tracks and slow changes, None: none)."""

    plan: _LoopPlan
    state: _BatchState
    log: _BatchLog
    tracks: list
    drifts: list


def _start_batch(specs: list[FlightSpec], af: Airframe, cfg: SimConfig,
                 track_cfgs: Sequence[SimConfig] | None) -> _Batch:
    """The batch's tracks, vehicles (domain draws applied), controller, initial states and empty
    log; ``track_cfgs[b]`` (default ``cfg``) makes flight b's tracks."""
    B, N = len(specs), af.n_motors
    tm = cfg.timing
    dt_c = 1.0 / tm.rate_loop_hz
    log_every = int(round(tm.rate_loop_hz / tm.log_hz))
    n_ctrl = int(math.ceil(max(s.end_s for s in specs) / dt_c)) + 1
    # each flight's tracks to its own end (its draws never depend on the other flights of the batch),
    # held at their last values after it (a flight is frozen after its end); the loop reads them
    # stacked a block of steps at a time
    tracks = [make_tracks(s, c, s.end_s) for s, c in zip(specs, track_cfgs or [cfg] * B)]
    setpoints = _Blocks([[getattr(tr, name) for tr in tracks] for name in
                         ("pos_sp_m", "vel_ff_ms", "yaw_sp_rad", "yawrate_ff_rad_s", "wind_ms", "gyro_noise_rad_s")], B)
    bias = np.stack([tr.gyro_bias_rad_s for tr in tracks])  # (B, 3)

    dom = [s.domain for s in specs]
    drifts = [tr.drift for tr in tracks]
    # a payload dropped in flight was carried from the start
    carried = np.array([-min(float(dr.mass_delta_kg.min()), 0.0) if dr is not None else 0.0 for dr in drifts])
    mass = np.array([af.mass_kg * d.mass_scale + s.payload_kg for s, d in zip(specs, dom)]) + carried
    phys = Physics(af, mass, 1.0 / tm.physics_hz)
    ctrl = Px4LikeController(af, cfg.control, dt_c, cfg.sensors.gyro_cutoff_hz)
    if any(d != dom[0] for d in dom) or dom[0] != type(dom[0])():   # domain randomisation on
        apply_domain(phys, ctrl, dom, af, cfg, dt_c)
    drift = _batch_drift(drifts, N, phys, mass)
    manual = _batch_manual(specs, tracks, cfg)
    delay_c = np.array([d.control_latency_steps for d in dom])      # rate-loop steps
    delay_l = np.array([d.log_latency_steps for d in dom])
    hist_len = int(max(delay_c.max(), delay_l.max())) + 1

    onset = np.array([s.onset_s for s in specs])
    end = np.array([s.end_s for s in specs])
    fm = np.array([s.fault_motor for s in specs])
    fault_gain = np.ones((B, N))
    for b, s in enumerate(specs):
        if s.fault_motor > 0:
            fault_gain[b, s.fault_motor - 1] = math.sqrt(s.severity)  # thrust ~ w^2

    n_log = (n_ctrl - 1) // log_every + 1
    log = _BatchLog({k: np.zeros((n_log, B, d)) for k, d in (("rate", 3), ("rate_sp", 3), ("pos", 3), ("pos_sp", 3),
                                                              ("vel", 3), ("euler", 3), ("w", N), ("u", N))},
                    np.zeros((n_log, B), bool), np.full(B, np.inf), np.full(B, np.inf))
    # never fewer than 2 rows: numpy's matmul of a single row takes another path (a dot product instead
    # of gemv) whose sums can differ in the last bit; from 2 rows on, no row depends on the others
    plan = _LoopPlan(dt_c=dt_c, n_ctrl=n_ctrl, n_sub=int(round(tm.physics_hz / tm.rate_loop_hz)), log_every=log_every,
                     n_log=n_log, hist_len=hist_len, idle_until=cfg.mission.arm_idle_s,
                     first_onset=float(onset[fm > 0].min()) if (fm > 0).any() else math.inf,
                     live_until=end + _DONE_MARGIN_S, n_min=min(B, 2), control=cfg.control)
    # the loop works on the first n flights (views of the batch's arrays); the log and the impact /
    # lift-off times are written through views of the whole batch's arrays
    state = _BatchState(
        setpoints=setpoints, bias=bias, w_hist=np.zeros((hist_len, B, N)), r_hist=np.zeros((hist_len, B, 3)),
        cols=np.arange(B), delay_c=delay_c, delay_l=delay_l, st=ctrl.init_state(B),
        body=phys.initial_state(B, N, setpoints.rows(0)[2]), rate_f=np.zeros((B, 3)), onset=onset, end=end, fm=fm,
        fault_gain=fault_gain, phys=phys, ctrl=ctrl, drift=drift, manual=manual, log=dict(log.rows),
        log_ground=log.on_ground, impact_s=log.impact_s, liftoff_s=log.liftoff_s)
    return _Batch(plan, state, log, tracks, drifts)


def _step(k: int, t: float, s: _BatchState, plan: _LoopPlan, log: _BatchLog, resp) -> None:
    """Rate-loop step k at time t (s) of the state's flights: setpoints (the response's hooks first),
    gyro, position, attitude and rate control, allocation, the failed motors, latencies, the log row
    (every ``plan.log_every`` steps) and the physics sub-steps with their impacts and lift-offs."""
    n, ctrl, body, manual, gains = s.n, s.ctrl, s.body, s.manual, plan.control
    pos_sp, vel_ff, yaw_sp, yawrate_ff, wind, noise = s.setpoints.rows(k)      # (n, ...) each
    told = None
    if resp is not None:
        resp.tell_due(t, n, body)
        pos_sp, vel_ff, yaw_sp, yawrate_ff = resp.setpoints(t, n, pos_sp, vel_ff, yaw_sp, yawrate_ff)
        told = resp.told_mask(n)
    gyro = body.omega + s.bias + noise
    s.rate_f = rate_f = ctrl.filter_gyro(s.st, gyro, s.rate_f)
    on_ground = body.on_ground & ~body.airborne_once
    q_sp, thrust = ctrl.position(s.st, body.pos, body.vel, pos_sp, vel_ff, yaw_sp, on_ground)
    if manual is not None:
        q_auto, thrust_auto = q_sp, thrust
        q_sp, thrust = manual.attitude(k, t, q_sp, thrust, body.q, yaw_sp, gains)
        if told is not None:                                         # a told flight lands, the pilot lets go
            q_sp, thrust = np.where(told[:, None], q_auto, q_sp), np.where(told, thrust_auto, thrust)
    if t < plan.idle_until:
        thrust = np.full(n, gains.thr_min)
    rate_sp = ctrl.attitude(body.q, q_sp, yawrate_ff)
    if manual is not None:
        rate_auto = rate_sp
        rate_sp = manual.rates(k, t, rate_sp, body.q)
        if told is not None:
            rate_sp = np.where(told[:, None], rate_auto, rate_sp)
    torque = ctrl.rate(s.st, rate_f, rate_sp, on_ground)
    u = ctrl.allocate(torque, thrust) if resp is None else ctrl.allocate(torque, thrust, resp.mix_t(n))
    w_ref = s.phys.rotor_ref(u)
    if t >= plan.first_onset:                                        # no motor has failed before
        faulted = (s.fm > 0) & (t >= s.onset)
        w_ref = np.where(faulted[:, None], w_ref * s.fault_gain, w_ref)
    hist_len = plan.hist_len
    if hist_len > 1:  # control and logging latency: use the command / rate of d steps ago
        s.w_hist[k % hist_len], s.r_hist[k % hist_len] = w_ref, rate_f
        w_ref = s.w_hist[np.maximum(k - s.delay_c, 0) % hist_len, s.cols]
        rate_log = s.r_hist[np.maximum(k - s.delay_l, 0) % hist_len, s.cols]
    else:
        rate_log = rate_f
    if k % plan.log_every == 0:
        i = k // plan.log_every
        Lv = s.log
        Lv["rate"][i], Lv["rate_sp"][i] = rate_log, rate_sp
        Lv["pos"][i], Lv["vel"][i], Lv["euler"][i] = body.pos, body.vel, Q.to_euler(body.q)
        Lv["w"][i], Lv["u"][i], Lv["pos_sp"][i] = body.rotor_w, u, pos_sp
        s.log_ground[i] = body.on_ground
        if resp is not None:
            resp.stream(i, t, n, log.rows, ctrl.hover_u, s.impact_s, s.end, body)
    _physics(k, t, s, plan, w_ref, wind, resp)


def _physics(k: int, t: float, s: _BatchState, plan: _LoopPlan, w_ref: np.ndarray, wind: np.ndarray, resp) -> None:
    """Step k's slow changes and ``plan.n_sub`` physics sub-steps under the motor speed commands
    ``w_ref`` (n, N) rad/s and ``wind`` (n, 3) m/s (flights that have crashed or ended stay frozen);
    the impacts and lift-offs of the step are dated t (s), whichever sub-step they happen in."""
    body, phys = s.body, s.phys
    frozen = body.impact | (t > s.end)
    if s.drift is not None:
        s.drift.apply(k, phys)
    # phys.step replaces the flags by new arrays, so these keep the values before it
    was_impact, was_air = body.impact, body.airborne_once
    for _ in range(plan.n_sub):
        if resp is None:
            phys.step(body, w_ref, wind, frozen)
        else:                                                        # the touchdown's vertical speed
            vz, before = body.vel[:, 2], body.impact
            phys.step(body, w_ref, wind, frozen)
            resp.record_impacts(body.impact > before, vz, s.n)
    s.impact_s[body.impact > was_impact] = t                         # True > False: newly set
    s.liftoff_s[body.airborne_once > was_air] = t


def _flight_result(b: int, s: FlightSpec, batch: _Batch, af: Airframe, cfg: SimConfig, resp) -> FlightResult:
    """Flight b's result from the batch's log after the loop: its rows up to its end or impact, the
    log quirks of its domain draw (noise, vibration, topic rate), its log start, and its end reason."""
    log, tracks, drifts, N = batch.log, batch.tracks, batch.drifts, af.n_motors
    L, impact_s, liftoff_s = log.rows, log.impact_s[b], float(log.liftoff_s[b])
    t_log = np.arange(batch.plan.n_log) / cfg.timing.log_hz
    stop = min(s.end_s, impact_s)
    n = int(np.searchsorted(t_log, stop + 1e-9, side="right"))
    n = max(n, 1)
    tt = t_log[:n]
    label = np.where((s.fault_motor > 0) & (tt >= s.onset_s - 1e-9), s.fault_motor, 0).astype(np.int8)
    rate, rate_sp = L["rate"][:n, b], L["rate_sp"][:n, b]
    if s.domain.log_noise_rad_s:
        noise = flight_rng(s.seed, s.index, 3).normal(0.0, s.domain.log_noise_rad_s, rate.shape)
        if drifts[b] is not None and drifts[b].vibration_exponent > 0:   # vibration grows with thrust
            thrust_rel = L["u"][:n, b].mean(axis=1) / batch.state.ctrl.hover_u
            noise *= (np.maximum(thrust_rel, 0.0) ** drifts[b].vibration_exponent)[:, None]
        rate = rate + noise
    if s.domain.topic_rate_hz:
        rate = topic_hold(rate, cfg.timing.log_hz, s.domain.topic_rate_hz, s.domain.topic_phase[0])
        rate_sp = topic_hold(rate_sp, cfg.timing.log_hz, s.domain.topic_rate_hz, s.domain.topic_phase[1])
    first = _log_start(s, cfg, liftoff_s, tt)
    if first:
        tt, label, rate, rate_sp = tt[first:], label[first:], rate[first:], rate_sp[first:]
    land_s = tracks[b].land_s
    landed = np.isfinite(land_s) and np.isfinite(impact_s) and impact_s >= land_s
    extra = {}
    if tracks[b].manoeuvres:
        flown = [mv for mv in tracks[b].manoeuvres if not (np.isfinite(land_s) and mv.start_s >= land_s)]
        extra["manoeuvres"] = pilot.plan_json(flown)
    if drifts[b] is not None:
        extra.update(drifts[b].row, drift_rotor_wear_motor=drifts[b].wear_motor(N) + 1
                     if drifts[b].rotor_wear is not None else 0)
    if np.isfinite(land_s):
        extra["land_s"] = round(land_s, 6)
    if cfg.mission.log_start_fraction > 0:
        extra["log_start_s"] = round(float(tt[0]), 6)
    keep = slice(first, n)
    return FlightResult(
        spec=s, airframe=af.name, n_motors=N, t_s=tt,
        rates_rad_s=rate.astype(np.float32), rates_sp_rad_s=rate_sp.astype(np.float32),
        label=label, pos_m=L["pos"][keep, b], vel_ms=L["vel"][keep, b], euler_rad=L["euler"][keep, b],
        rotor_w_rad_s=L["w"][keep, b], u=L["u"][keep, b], pos_sp_m=L["pos_sp"][keep, b],
        on_ground=log.on_ground[keep, b],
        end_reason="landed" if landed else
        "impact" if np.isfinite(impact_s) and impact_s <= s.end_s else "post_fault_elapsed",
        end_s=float(tt[-1]), liftoff_s=liftoff_s, extra=extra,
        response=None if resp is None else resp.result(b),
    )


def _log_start(spec: FlightSpec, cfg: SimConfig, liftoff_s: float, t_s) -> int:
    """The first logged row of a flight whose log starts in flight (stream 7: with probability
    ``mission.log_start_fraction``, ``log_start_s`` after lift-off, at least 1 s before a fault and
    4 s before the end: every log stays above validation's 2 s minimum), else 0."""
    m = cfg.mission
    if m.log_start_fraction <= 0 or not np.isfinite(liftoff_s):
        return 0
    rng = flight_rng(spec.seed, spec.index, 7)
    if rng.random() >= m.log_start_fraction:
        return 0
    start = liftoff_s + float(rng.uniform(*m.log_start_s))
    latest = min(float(t_s[-1]) - 4.0, spec.onset_s - 1.0 if spec.fault_motor else math.inf)
    start = min(start, latest)
    return max(int(np.searchsorted(t_s, start - 1e-9)), 0) if start > t_s[0] else 0


class _Blocks:
    """Per-step series of the batch's flights, read row by row: :meth:`rows` gives row k of each
    series for the first n flights, (n, ...) each. ``series``: per series a list over the flights
    of arrays (T_b, ...) along the rate-loop steps, each held at its last row after T_b (a length-1
    array: the same row at every step). The rows are stacked a block of ``size`` steps at a time
    (copies of the flights' values): a whole-flight (T, B, ...) stack would cost memory and time for
    the steps of flights that have ended."""

    def __init__(self, series: Sequence[list], n: int, size: int = 512):
        self.series, self.n, self.size = series, n, size
        self.k0 = self.k1 = 0
        self.blocks: tuple = ()

    def keep_first(self, n: int) -> None:
        """Rows of the first n flights only from now on."""
        self.n = n
        self.blocks = tuple(b[:, :n] for b in self.blocks)

    def rows(self, k: int) -> tuple:
        """Row k of each series, (n, ...) each."""
        if not self.k0 <= k < self.k1:
            self.k0, self.k1 = k, k + self.size
            self.blocks = tuple(_stack_rows(arrays, k, k + self.size, self.n) for arrays in self.series)
        j = k - self.k0
        return tuple(b[j] for b in self.blocks)


def _stack_rows(arrays: list, k0: int, k1: int, n: int) -> np.ndarray:
    """Rows k0 .. k1-1 of the first n flights' arrays (T_b, ...), stacked (k1 - k0, n, ...), each
    array held at its last row after T_b."""
    first = arrays[0]
    out = np.empty((k1 - k0, n) + first.shape[1:], dtype=first.dtype)
    for b in range(n):
        a = arrays[b]
        m = min(max(len(a) - k0, 0), k1 - k0)          # rows of a inside the block
        out[:m, b] = a[k0:k0 + m]
        if m < k1 - k0:
            out[m:, b] = a[-1]
    return out


class _BatchDrift:
    """The batch's slow changes per rate-loop step, from the flights' drift tracks (T_b,) (held
    after their end; flights without drift: factor 1, nothing added): the thrust factor, the mass
    change (kg, on ``mass_kg`` (B,)), the worn rotor's lost thrust fraction on rotor ``wear_motor``
    (B,) 0-based; ``k_thrust`` (B,) and ``rotor_gain`` (B, N) the physics' values without them."""

    def __init__(self, series: _Blocks, mass_kg: np.ndarray, wear_motor: np.ndarray, k_thrust: np.ndarray,
                 rotor_gain: np.ndarray):
        self.series, self.mass_kg, self.wear_motor = series, mass_kg, wear_motor
        self.k_thrust, self.rotor_gain = k_thrust, rotor_gain
        self.flights = np.arange(rotor_gain.shape[0])    # the batch's rows, for the worn rotors

    def keep_first(self, n: int) -> "_BatchDrift":
        """The drift of the first n flights."""
        self.series.keep_first(n)
        return _BatchDrift(self.series, self.mass_kg[:n], self.wear_motor[:n], self.k_thrust[:n],
                           self.rotor_gain[:n])

    def apply(self, k: int, phys: Physics) -> None:
        """Set the physics' thrust constants, masses and rotor factors of step k."""
        thrust_factor, mass_delta, wear = self.series.rows(k)
        phys.kT = self.k_thrust * thrust_factor
        phys.mass = self.mass_kg + mass_delta
        gain = self.rotor_gain.copy()
        gain[self.flights, self.wear_motor] *= 1.0 - wear
        phys.rotor_gain = gain


def _batch_drift(drifts: list, N: int, phys: Physics, mass: np.ndarray) -> _BatchDrift | None:
    if all(d is None for d in drifts):
        return None
    B = len(drifts)
    one, zero = np.ones(1), np.zeros(1)
    tf = [one if d is None else d.thrust_factor for d in drifts]
    dm = [zero if d is None else d.mass_delta_kg for d in drifts]
    wear = [zero if d is None or d.rotor_wear is None else d.rotor_wear for d in drifts]
    motor = np.array([0 if d is None or d.rotor_wear is None else d.wear_motor(N) for d in drifts], dtype=np.int64)
    gain = phys.rotor_gain if phys.rotor_gain is not None else np.ones((B, N))
    return _BatchDrift(_Blocks([tf, dm, wear], B), mass, motor, phys.kT.copy(), gain)


@dataclass
class _BatchManual:
    """The batch's manual Stabilized / Acro flights: which flights (B,) fly which mode from when
    (mission start, s); the Stabilized flights' attitude setpoints (rows (n_stab, 4) per step) and
    the Acro flights' sticks (rows (n_acro, 3) [roll, pitch, yaw]), in the columns ``stab_cols`` /
    ``acro_cols`` (increasing)."""

    manual: np.ndarray
    start_s: np.ndarray
    stab_cols: np.ndarray
    q_stab: _Blocks
    acro_cols: np.ndarray
    acro_sticks: _Blocks
    level_per_s: float

    def __post_init__(self):
        # which flights fly their manual mode changes only at a mission start, so the masks of it
        # are kept from one start to the next (the loop's t only grows); recomputed from t >= _next
        self._starts = sorted(set(self.start_s[self.manual].tolist()))
        self._next = -math.inf
        self._rmax = DEFAULT_PARAMS.acro_rate_max_rad_s

    def _update(self, t: float) -> None:
        """The masks at time t: ``_on`` (B,) manual flights flying their mode, ``_stab`` / ``_acro``
        (their columns, and the rows of q_stab / acro_sticks: a mask, or every row)."""
        if t < self._next:
            return
        on = self.manual & (t >= self.start_s)
        self._on, self._any = on, bool(on.any())
        sel = []
        for cols in (self.stab_cols, self.acro_cols):
            rows = on[cols]
            sel.append((cols, slice(None)) if rows.all() else (cols[rows], rows))
        self._stab, self._acro = sel
        later = [s for s in self._starts if s > t]
        self._next = later[0] if later else math.inf

    def keep_first(self, n: int) -> "_BatchManual":
        """The manual flights among the first n (the columns are increasing: a prefix of each)."""
        n_stab, n_acro = int(np.searchsorted(self.stab_cols, n)), int(np.searchsorted(self.acro_cols, n))
        self.q_stab.keep_first(n_stab)
        self.acro_sticks.keep_first(n_acro)
        return _BatchManual(self.manual[:n], self.start_s[:n], self.stab_cols[:n_stab], self.q_stab,
                            self.acro_cols[:n_acro], self.acro_sticks, self.level_per_s)

    def attitude(self, k: int, t: float, q_sp, thrust, q, yaw_sp, gains):
        """Stabilized: the stick attitude; both modes: the altitude-holding pilot's thrust."""
        self._update(t)
        if not self._any:
            return q_sp, thrust
        hold = pilot.attitude_hold_thrust(thrust, q_sp, q, gains.thr_min, gains.thr_max)
        thrust = np.where(self._on, hold, thrust)
        cols, rows = self._stab
        if len(cols):
            q_sp = q_sp.copy()
            q_sp[cols] = self.q_stab.rows(k)[0][rows]
        return q_sp, thrust

    def rates(self, k: int, t: float, rate_sp, q):
        """Acro: the stick rates plus the pilot's levelling."""
        if not len(self.acro_cols):
            return rate_sp
        self._update(t)
        cols, rows = self._acro
        if not len(cols):
            return rate_sp
        rate_sp = rate_sp.copy()
        rate_sp[cols] = pilot.acro_rates(self.acro_sticks.rows(k)[0][rows], Q.roll_pitch(q[cols]), self.level_per_s,
                                         DEFAULT_PARAMS, self._rmax)
        return rate_sp


def _batch_manual(specs, tracks, cfg: SimConfig) -> _BatchManual | None:
    stab = np.flatnonzero([s.mission == "manual_stabilized" for s in specs])
    acro = np.flatnonzero([s.mission == "manual_acro" for s in specs])
    if not (len(stab) or len(acro)):
        return None
    q_stab = _Blocks([[tracks[b].q_manual for b in stab] or [np.zeros((1, 4))]], len(stab))
    acro_sticks = _Blocks([[tracks[b].sticks[:, :3] for b in acro] or [np.zeros((1, 3))]], len(acro))
    manual = np.zeros(len(specs), bool)
    manual[stab], manual[acro] = True, True
    return _BatchManual(manual, np.array([s.mission_start_s for s in specs]), stab, q_stab, acro, acro_sticks,
                        cfg.mission.pilot_level_per_s)


def topic_hold(x: np.ndarray, log_hz: float, rate_hz: float, phase: float) -> np.ndarray:
    """x (T, k) on the log grid (t_i = i / log_hz), as a topic published at ``rate_hz`` below the log
    rate and put back on the grid by zero-order hold (what ingest does with a PX4 log whose rate
    topics come at 20-30 Hz): row i holds the latest sample published at or before t_i. The sample
    published at s_j = (phase + j) / rate_hz carries x at the last grid step at or before s_j;
    ``phase`` in [0, 1) of a period. Rows before the first sample keep their own value. A copy; x
    itself when ``rate_hz`` is not below ``log_hz``."""
    if not 0.0 < rate_hz < log_hz:
        return x
    T = len(x)
    i = np.arange(T)
    j = np.maximum(np.floor(i / log_hz * rate_hz - phase + 1e-9), 0.0)     # latest sample with s_j <= t_i
    src = np.floor((phase + j) / rate_hz * log_hz + 1e-9).astype(np.int64)
    return x[np.minimum(src, i)]
