"""Flyability of drawn vehicles: every flight's domain draw must fly like a tuned vehicle.

A draw of ``simulate.domain`` sets the vehicle (mass with payload, inertia, thrust and moment
constants, rotor spread, motor lag) and the rate loop (filter cutoff, gains, motor-command
latency) independently, and some combinations leave the rate loop without margin: 8 ms of
command latency with gains at or above nominal rings, or grows into a roll limit cycle near
10 Hz. A PX4 vehicle flown with such a tune would be retuned; a detector trained on it would
learn that violent oscillation is healthy.

The check (:func:`ring_decay_per_s`) flies each drawn vehicle from hover, held level by the
PX4-like attitude and rate loops of :mod:`pipeline.sim.control` at its own hover thrust, through
the same physics, rate filter, gains and command latency as a flight, with no wind and no gyro
noise, for ``late_s[1]`` seconds after a kick ``kick_rad_s`` on the body rates. The ringing is
the RMS (3-axis norm) of the true body rate's change from one rate-loop step to the next: the
kick's rate-loop ringing dominates it, the attitude loop's slower recovery hardly moves it. Its
decay rate ``ln(ringing in early_s / ringing in late_s) / (time between the windows' centres)``,
in 1/s, must be at least ``min_decay_per_s``. The rate loop is homogeneous in the kick's size
(up to saturation), so the rate barely depends on it. Without gyro noise the check is, if
anything, stricter than a flight: the motors' faster spin-up than spin-down then sees only the
ringing, which noise would otherwise partly average out.

:func:`flyable_specs` replaces a draw that fails by the next draw of the flight's own domain
stream (:func:`pipeline.sim.scenario.domain_draws`), at most ``max_draws`` draws per flight, and
records the redraws and the accepted draw's decay rate in the spec (``domain_redraws`` and
``domain_ring_decay_per_s`` in the manifest). The check batches flights in chunks of
``batch_size`` in a fixed order, so the same params always give the same draws.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from pipeline.common.errors import ParamError
from pipeline.sim.airframes import Airframe, G
from pipeline.sim.config import SimConfig
from pipeline.sim.control import Px4LikeController
from pipeline.sim.dynamics import BodyState, Physics
from pipeline.sim.scenario import FlightSpec, domain_draws, domain_is_on
from pipeline.sim.simulator import apply_domain

_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])  # attitude setpoint: level, yaw 0
_START_ALTITUDE_M = 100.0                # far above the ground for the check's second or so
_LOOKAHEAD = 4                           # draws checked at once per failing flight (speed only: each flight
                                         # takes its first passing draw in stream order whatever this is)


def ring_decay_per_s(specs: Sequence[FlightSpec], af: Airframe, cfg: SimConfig) -> np.ndarray:
    """The decay rate (1/s) of each flight's rate-loop ringing after the check's kick, shape (B,)
    (+inf when the ringing has died out to nothing by ``late_s``)."""
    fl = cfg.flyability
    out = [_ring_decay(list(specs[i:i + cfg.batch_size]), af, cfg, fl) for i in range(0, len(specs), cfg.batch_size)]
    return np.concatenate(out) if out else np.zeros(0)


def _ring_decay(specs: list[FlightSpec], af: Airframe, cfg: SimConfig, fl) -> np.ndarray:
    B, N = len(specs), af.n_motors
    tm = cfg.timing
    dt_c = 1.0 / tm.rate_loop_hz
    n_sub = int(round(tm.physics_hz / tm.rate_loop_hz))
    dom = [s.domain for s in specs]
    mass = np.array([af.mass_kg * d.mass_scale + s.payload_kg for s, d in zip(specs, dom)])
    phys = Physics(af, mass, 1.0 / tm.physics_hz)
    ctrl = Px4LikeController(af, cfg.control, dt_c, cfg.sensors.gyro_cutoff_hz)
    apply_domain(phys, ctrl, dom, af, cfg, dt_c)
    # The drawn vehicle's own hover: equal commands whose thrust carries its weight (as the
    # velocity loop's integrator settles in flight).
    rotor_sum = phys.rotor_gain.sum(axis=1) if phys.rotor_gain is not None else np.full(B, float(N))
    w_hover = np.sqrt(mass * G / (phys.kT * rotor_sum))
    thrust = np.clip((w_hover - af.cmd_offset_rad_s) / af.cmd_slope_rad_s, 0.0, 1.0)
    delay = np.array([d.control_latency_steps for d in dom])
    hist_len = int(delay.max()) + 1
    w_hist = np.zeros((hist_len, B, N))
    cols = np.arange(B)

    kick = np.broadcast_to(np.asarray(fl.kick_rad_s, float), (B, 3)).copy()
    st = ctrl.init_state(B)
    st.rate_prev = kick.copy()                 # the filter has seen the kicked rate: no D-term spike
    rate_f = kick.copy()
    body = BodyState(pos=np.tile([0.0, 0.0, -_START_ALTITUDE_M], (B, 1)), vel=np.zeros((B, 3)),
                     q=np.tile(_LEVEL, (B, 1)), omega=kick.copy(), rotor_w=np.repeat(w_hover[:, None], N, axis=1),
                     on_ground=np.zeros(B, bool), airborne_once=np.ones(B, bool), impact=np.zeros(B, bool))
    q_sp = np.tile(_LEVEL, (B, 1))
    no_yawrate, still_air = np.zeros(B), np.zeros((B, 3))
    nobody = np.zeros(B, bool)                 # no flight on the ground, none frozen
    n = int(math.ceil(fl.late_s[1] / dt_c - 1e-9)) + 1
    omega = np.empty((n, B, 3))
    for k in range(n):
        omega[k] = body.omega
        rate_f = ctrl.filter_gyro(st, body.omega, rate_f)
        rate_sp = ctrl.attitude(body.q, q_sp, no_yawrate)
        u = ctrl.allocate(ctrl.rate(st, rate_f, rate_sp, nobody), thrust)
        w_ref = phys.rotor_ref(u)
        if hist_len > 1:  # command latency, exactly as in a flight
            w_hist[k % hist_len] = w_ref
            w_ref = w_hist[np.maximum(k - delay, 0) % hist_len, cols]
        for _ in range(n_sub):
            phys.step(body, w_ref, still_air, nobody)

    step = np.linalg.norm(np.diff(omega, axis=0), axis=2)      # (n - 1, B): change over step k -> k + 1
    t_step = (np.arange(n - 1) + 1) * dt_c

    def ringing(window):
        inside = (t_step >= window[0] - 1e-9) & (t_step <= window[1] + 1e-9)
        return np.sqrt(np.mean(step[inside] ** 2, axis=0))

    early, late = ringing(fl.early_s), ringing(fl.late_s)
    span = 0.5 * (fl.late_s[0] + fl.late_s[1] - fl.early_s[0] - fl.early_s[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.log(early / late) / span
    return np.where(late > 0, rate, np.inf)


def flyable_specs(specs: Sequence[FlightSpec], af: Airframe, cfg: SimConfig) -> list[FlightSpec]:
    """``specs`` (drawn by :func:`pipeline.sim.scenario.draw_spec`) with every domain draw flyable:
    each flight keeps the first draw of its domain stream that passes, with ``domain_redraws`` the
    number of draws before it. Specs come back unchanged when the check is off or the domain draws
    nothing. Raises :class:`ParamError` naming ``simulate.flyability.max_draws`` when a flight finds
    no flyable draw in ``max_draws`` draws."""
    fl = cfg.flyability
    out = list(specs)
    if not fl.enabled or not domain_is_on(cfg) or not out:
        return out
    decay = ring_decay_per_s(out, af, cfg)
    failed = [i for i, rate in enumerate(decay) if not rate >= fl.min_decay_per_s]
    for i, rate in enumerate(decay):
        out[i] = dataclasses.replace(out[i], domain_ring_decay_per_s=float(rate))
    streams = {}
    for i in failed:
        streams[i] = domain_draws(out[i].seed, out[i].index, af.n_motors, cfg)
        next(streams[i])                                   # the flight's first draw, already checked
    while failed:
        # The next few draws of every failing flight at once (one batch costs little more than one
        # draw); each flight takes the first that passes, so the result is that of one at a time.
        cands = [(i, out[i].domain_redraws + j + 1, next(streams[i]))
                 for i in failed for j in range(min(_LOOKAHEAD, fl.max_draws - 1 - out[i].domain_redraws))]
        if not cands:
            worst = out[failed[0]]
            raise ParamError("simulate.flyability.max_draws",
                             f"{len(failed)} flights found no flyable vehicle in {fl.max_draws} draws (first "
                             f"{worst.flight_id}: its last draw's rate-loop ringing decays at "
                             f"{worst.domain_ring_decay_per_s:.2f} 1/s, below simulate.flyability.min_decay_per_s "
                             f"{fl.min_decay_per_s:g}); narrow simulate.domain (control_latency_s, rate_gain_scale, "
                             "gyro_cutoff_scale), soften simulate.control.rate_p/i/d, or allow more draws")
        rates = ring_decay_per_s([dataclasses.replace(out[i], domain=d) for i, _, d in cands], af, cfg)
        done = set()
        for (i, redraws, d), rate in zip(cands, rates):
            if i in done:
                continue
            out[i] = dataclasses.replace(out[i], domain=d, domain_redraws=redraws, domain_ring_decay_per_s=float(rate))
            if rate >= fl.min_decay_per_s:
                done.add(i)
        failed = [i for i in failed if i not in done]
    return out


def redraw_summary(specs: Sequence[FlightSpec]) -> dict:
    """What the flyability check did to a dataset: flights, flights redrawn, redraws in all, the most
    redraws of one flight, and the smallest accepted decay rate (1/s; None when nothing was checked)."""
    redraws = [s.domain_redraws for s in specs]
    decay = [s.domain_ring_decay_per_s for s in specs if not math.isnan(s.domain_ring_decay_per_s)]
    return {"flights": len(redraws), "redrawn_flights": sum(r > 0 for r in redraws), "redraws": sum(redraws),
            "max_redraws": max(redraws, default=0), "min_decay_per_s": min(decay) if decay else None}


def describe_redraws(summary: dict) -> str:
    """One line for a stage's log from :func:`redraw_summary`."""
    if summary["min_decay_per_s"] is None:
        return f"flyability: {summary['flights']} flights, no drawn vehicle checked (check off or domain off)"
    return (f"flyability: {summary['redrawn_flights']} of {summary['flights']} drawn vehicles redrawn "
            f"({summary['redraws']} redraws, at most {summary['max_redraws']} for one flight); slowest accepted "
            f"rate-loop ringing decay {summary['min_decay_per_s']:.2f} 1/s")
