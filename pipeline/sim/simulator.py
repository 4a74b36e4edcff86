"""The flight simulator: runs batches of flights as arrays and returns their 50 Hz logs.

Loop per rate-loop step (default 250 Hz): gyro sample (true rate + turn-on bias + noise),
low-pass -> position/velocity -> attitude -> rate -> allocation -> motor commands -> fault ->
``physics_hz / rate_loop_hz`` physics sub-steps. The logged rate is the filtered gyro rate (as
PX4's vehicle_angular_velocity), the logged setpoint the attitude loop's output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import Iterable, Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.common.parallel import ParallelConfig, map_tasks
from pipeline.sim import pilot
from pipeline.sim import quaternion as Q
from pipeline.sim.airframes import Airframe
from pipeline.sim.config import SimConfig
from pipeline.sim.control import Px4LikeController
from pipeline.sim.dynamics import Physics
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
                     batch_sizes: Sequence[int] | None = None) -> list[FlightResult]:
    """Simulate the flights in batches of ``cfg.batch_size`` (or of ``batch_sizes``, consecutive
    flights each, summing to ``len(specs)``); results in the order of ``specs``.

    Each batch (its flights integrated together as arrays) is one task, run where ``parallel``
    says (None: here, one after the other). The batches do not depend on ``parallel``, so
    neither do the results. ``progress`` None shows a tqdm bar only on a terminal; tasks in
    worker processes show none.
    """
    if batch_sizes is None:
        batch_sizes = [min(cfg.batch_size, len(specs) - i) for i in range(0, len(specs), cfg.batch_size)]
    if sum(batch_sizes) != len(specs) or any(int(n) < 1 for n in batch_sizes):
        raise ValueError(f"batch_sizes {list(batch_sizes)} must be >= 1 each and sum to {len(specs)} flights")
    starts = np.cumsum([0] + [int(n) for n in batch_sizes])
    batches = [list(specs[a:b]) for a, b in zip(starts[:-1], starts[1:])]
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
    items = [(list(specs[a:b]), list(responses[a:b]), track_cfgs[a:b]) for a, b in zip(starts[:-1], starts[1:])]
    task = partial(_respond_batch, af=airframe, cfg=cfg, closed_loop=closed_loop, keep_samples=keep_samples)
    return [r for batch in map_tasks(task, items, parallel) for r in batch]


def _respond_batch(item, af: Airframe, cfg: SimConfig, closed_loop, keep_samples: bool) -> list[FlightResult]:
    """One batch of :func:`simulate_responses`: (specs, responses) integrated together, longest first."""
    specs, responses, track_cfgs = item
    order = sorted(range(len(specs)), key=lambda b: (-specs[b].end_s, b))
    res = _integrate_batch([specs[b] for b in order], af, cfg, False, [responses[b] for b in order], closed_loop,
                           keep_samples, [track_cfgs[b] for b in order])
    out: list = [None] * len(specs)
    for b, r in zip(order, res):
        out[b] = r
    return out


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


def _simulate_batch(specs: list[FlightSpec], af: Airframe, cfg: SimConfig,
                    progress: bool | None) -> list[FlightResult]:
    """The flights of one batch integrated together; results in the order of ``specs``.

    The batch runs longest flight first, so that the flights still flying are always the first
    ones: each flight's rows leave every per-flight array (as views of its first rows) once it has
    ended (down to two rows), and a batch of flights of different lengths costs less per step as
    it goes. In a batch of two flights or more a flight's numbers do not depend on the others
    (every operation is per flight; a single row takes another numpy path), so neither the order
    nor the shrinking changes them."""
    order = sorted(range(len(specs)), key=lambda b: (-specs[b].end_s, b))
    res = _integrate_batch([specs[b] for b in order], af, cfg, progress)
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
    B, N = len(specs), af.n_motors
    tm = cfg.timing
    dt_c = 1.0 / tm.rate_loop_hz
    n_sub = int(round(tm.physics_hz / tm.rate_loop_hz))
    log_every = int(round(tm.rate_loop_hz / tm.log_hz))
    t_end = max(s.end_s for s in specs)
    n_ctrl = int(math.ceil(t_end / dt_c)) + 1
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
    w_hist = np.zeros((hist_len, B, N))                            # recent motor speed commands
    r_hist = np.zeros((hist_len, B, 3))                            # recent filtered rates
    cols = np.arange(B)
    st = ctrl.init_state(B)
    body = phys.initial_state(B, N, setpoints.rows(0)[2])
    rate_f = np.zeros((B, 3))

    onset = np.array([s.onset_s for s in specs])
    end = np.array([s.end_s for s in specs])
    fm = np.array([s.fault_motor for s in specs])
    fault_gain = np.ones((B, N))
    for b, s in enumerate(specs):
        if s.fault_motor > 0:
            fault_gain[b, s.fault_motor - 1] = math.sqrt(s.severity)  # thrust ~ w^2
    idle_until = cfg.mission.arm_idle_s

    n_log = (n_ctrl - 1) // log_every + 1
    L = {k: np.zeros((n_log, B, d)) for k, d in
         (("rate", 3), ("rate_sp", 3), ("pos", 3), ("pos_sp", 3), ("vel", 3), ("euler", 3), ("w", N), ("u", N))}
    L_ground = np.zeros((n_log, B), bool)
    impact_t = np.full(B, np.inf)
    liftoff_t = np.full(B, np.inf)

    steps = tqdm(range(n_ctrl), desc=f"simulate {B} flights", unit="step", disable=None if progress is None else not progress,
                 leave=False)
    # the loop works on the first n_live flights (views of the batch's arrays); the log and the
    # impact / lift-off times are written through views of the whole batch's arrays
    n_live = B
    # never fewer than 2 rows: numpy's matmul of a single row takes another path (a dot product instead
    # of gemv) whose sums can differ in the last bit; from 2 rows on, no row depends on the others
    n_min = min(B, 2)
    live_until = end + _DONE_MARGIN_S                                # (B,) s, not increasing
    Lv, L_ground_v, impact_v, liftoff_v = L, L_ground, impact_t, liftoff_t
    any_fault = bool((fm > 0).any())
    first_onset = float(onset[fm > 0].min()) if any_fault else math.inf
    resp = None
    if responses is not None:
        resp = closed_loop.begin(BatchStart(specs, list(responses), af, ctrl, drifts, n_log, tm.log_hz,
                                            cfg.mission.log_start_fraction, keep_samples))
    for k in steps:
        t = k * dt_c
        if n_live > n_min and t > live_until[n_live - 1]:            # one flight or more has ended
            n_live = max(int(np.searchsorted(-live_until, -t, side="right")), n_min)  # those with t <= live_until
            n = n_live
            setpoints.keep_first(n)
            bias = bias[:n]
            w_hist, r_hist, cols, delay_c, delay_l = w_hist[:, :n], r_hist[:, :n], cols[:n], delay_c[:n], delay_l[:n]
            st, body, rate_f = st.keep_first(n), body.keep_first(n), rate_f[:n]
            onset, end, fm, fault_gain = onset[:n], end[:n], fm[:n], fault_gain[:n]
            phys.keep_first(n)
            ctrl.keep_first(n)
            if drift is not None:
                drift = drift.keep_first(n)
            if manual is not None:
                manual = manual.keep_first(n)
            Lv = {key: v[:, :n] for key, v in L.items()}
            L_ground_v, impact_v, liftoff_v = L_ground[:, :n], impact_t[:n], liftoff_t[:n]
        pos_sp, vel_ff, yaw_sp, yawrate_ff, wind, noise = setpoints.rows(k)      # (n_live, ...) each
        told = None
        if resp is not None:
            resp.tell_due(t, n_live, body)
            pos_sp, vel_ff, yaw_sp, yawrate_ff = resp.setpoints(t, n_live, pos_sp, vel_ff, yaw_sp, yawrate_ff)
            told = resp.told_mask(n_live)
        gyro = body.omega + bias + noise
        rate_f = ctrl.filter_gyro(st, gyro, rate_f)
        on_ground = body.on_ground & ~body.airborne_once
        q_sp, thrust = ctrl.position(st, body.pos, body.vel, pos_sp, vel_ff, yaw_sp, on_ground)
        if manual is not None:
            q_auto, thrust_auto = q_sp, thrust
            q_sp, thrust = manual.attitude(k, t, q_sp, thrust, body.q, yaw_sp, cfg.control)
            if told is not None:                                     # a told flight lands, the pilot lets go
                q_sp, thrust = np.where(told[:, None], q_auto, q_sp), np.where(told, thrust_auto, thrust)
        if t < idle_until:
            thrust = np.full(n_live, cfg.control.thr_min)
        rate_sp = ctrl.attitude(body.q, q_sp, yawrate_ff)
        if manual is not None:
            rate_auto = rate_sp
            rate_sp = manual.rates(k, t, rate_sp, body.q)
            if told is not None:
                rate_sp = np.where(told[:, None], rate_auto, rate_sp)
        torque = ctrl.rate(st, rate_f, rate_sp, on_ground)
        u = ctrl.allocate(torque, thrust) if resp is None else ctrl.allocate(torque, thrust, resp.mix_t(n_live))
        w_ref = phys.rotor_ref(u)
        if t >= first_onset:                                         # no motor has failed before
            faulted = (fm > 0) & (t >= onset)
            w_ref = np.where(faulted[:, None], w_ref * fault_gain, w_ref)
        if hist_len > 1:  # control and logging latency: use the command / rate of d steps ago
            w_hist[k % hist_len], r_hist[k % hist_len] = w_ref, rate_f
            w_ref = w_hist[np.maximum(k - delay_c, 0) % hist_len, cols]
            rate_log = r_hist[np.maximum(k - delay_l, 0) % hist_len, cols]
        else:
            rate_log = rate_f
        if k % log_every == 0:
            i = k // log_every
            Lv["rate"][i], Lv["rate_sp"][i] = rate_log, rate_sp
            Lv["pos"][i], Lv["vel"][i], Lv["euler"][i] = body.pos, body.vel, Q.to_euler(body.q)
            Lv["w"][i], Lv["u"][i], Lv["pos_sp"][i] = body.rotor_w, u, pos_sp
            L_ground_v[i] = body.on_ground
            if resp is not None:
                resp.stream(i, t, n_live, L, ctrl.hover_u, impact_v, end, body)
        frozen = body.impact | (t > end)
        if drift is not None:
            drift.apply(k, phys)
        # the step's impacts and lift-offs, at the step's time t whichever sub-step they happen in
        # (phys.step replaces the flags by new arrays, so these keep the values before it)
        was_impact, was_air = body.impact, body.airborne_once
        for _ in range(n_sub):
            if resp is None:
                phys.step(body, w_ref, wind, frozen)
            else:                                                    # the touchdown's vertical speed
                vz, before = body.vel[:, 2], body.impact
                phys.step(body, w_ref, wind, frozen)
                resp.record_impacts(body.impact > before, vz, n_live)
        impact_v[body.impact > was_impact] = t                       # True > False: newly set
        liftoff_v[body.airborne_once > was_air] = t

    results = []
    t_log = np.arange(n_log) / tm.log_hz
    for b, s in enumerate(specs):
        stop = min(s.end_s, impact_t[b])
        n = int(np.searchsorted(t_log, stop + 1e-9, side="right"))
        n = max(n, 1)
        tt = t_log[:n]
        label = np.where((s.fault_motor > 0) & (tt >= s.onset_s - 1e-9), s.fault_motor, 0).astype(np.int8)
        rate, rate_sp = L["rate"][:n, b], L["rate_sp"][:n, b]
        if s.domain.log_noise_rad_s:
            noise = flight_rng(s.seed, s.index, 3).normal(0.0, s.domain.log_noise_rad_s, rate.shape)
            if drifts[b] is not None and drifts[b].vibration_exponent > 0:   # vibration grows with thrust
                thrust_rel = L["u"][:n, b].mean(axis=1) / ctrl.hover_u
                noise *= (np.maximum(thrust_rel, 0.0) ** drifts[b].vibration_exponent)[:, None]
            rate = rate + noise
        if s.domain.topic_rate_hz:
            rate = topic_hold(rate, tm.log_hz, s.domain.topic_rate_hz, s.domain.topic_phase[0])
            rate_sp = topic_hold(rate_sp, tm.log_hz, s.domain.topic_rate_hz, s.domain.topic_phase[1])
        first = _log_start(s, cfg, float(liftoff_t[b]), tt)
        if first:
            tt, label, rate, rate_sp = tt[first:], label[first:], rate[first:], rate_sp[first:]
        land_s = tracks[b].land_s
        landed = np.isfinite(land_s) and np.isfinite(impact_t[b]) and impact_t[b] >= land_s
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
        results.append(FlightResult(
            spec=s, airframe=af.name, n_motors=N, t_s=tt,
            rates_rad_s=rate.astype(np.float32), rates_sp_rad_s=rate_sp.astype(np.float32),
            label=label, pos_m=L["pos"][keep, b], vel_ms=L["vel"][keep, b], euler_rad=L["euler"][keep, b],
            rotor_w_rad_s=L["w"][keep, b], u=L["u"][keep, b], pos_sp_m=L["pos_sp"][keep, b],
            on_ground=L_ground[keep, b],
            end_reason="landed" if landed else
            "impact" if np.isfinite(impact_t[b]) and impact_t[b] <= s.end_s else "post_fault_elapsed",
            end_s=float(tt[-1]), liftoff_s=float(liftoff_t[b]), extra=extra,
            response=None if resp is None else resp.result(b),
        ))
    return results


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
