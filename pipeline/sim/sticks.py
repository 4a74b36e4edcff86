"""The pilot's stick inputs: :func:`stick_profile` turns one manoeuvre (roll / pitch snaps, a yaw
spin, a hard stop, a climb or descent, a figure eight) into a deterministic (n, 4) stick array
[roll, pitch, yaw, throttle] in [-1, 1], sampled at ``rate_hz`` (Hz), moved by a first-order hand
lag and pushed into the end stop at full deflection. The sticks' conventions and what PX4's
manual modes make of them: :mod:`pipeline.sim.manual_modes`.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.common.errors import ParamError
from pipeline.sim.manual_modes import bounded_param, positive_param

STICK_KINDS = ("hover", "roll_snap", "pitch_snap", "yaw_spin", "stop", "climb", "descend", "figure_eight")

# stick_profile aims full deflections this far past the end stop (the pilot pushes into it).
END_STOP_PUSH = 1.2

_COMMON_SNAP = {"amplitude", "sign", "hold_s"}
_SHAPE_KEYS: dict[str, set[str]] = {
    "hover": set(),
    "roll_snap": _COMMON_SNAP | {"gap_s", "count"},
    "pitch_snap": _COMMON_SNAP | {"gap_s", "count"},
    "yaw_spin": _COMMON_SNAP,
    "stop": _COMMON_SNAP,
    "climb": {"amplitude", "hold_s"},
    "descend": {"amplitude", "hold_s"},
    "figure_eight": {"amplitude", "sign", "period_s", "loops"},
}


def stick_profile(kind: str, duration_s: float, rate_hz: float, rng: np.random.Generator,
                  **shape: float) -> np.ndarray:
    """Stick inputs of one manoeuvre: (n, 4) [roll, pitch, yaw, throttle] in [-1, 1] at rate_hz,
    ``n = floor(duration_s * rate_hz)`` samples at ``t = k / rate_hz``. All sticks start centred
    (throttle 0 = hold altitude in Altitude/Position, hover thrust in Stabilized).

    A pilot's hand moves the stick towards the commanded position as a first-order lag:
    ``y_k = y_{k-1} + (1 - exp(-dt / tau_s)) (x_k - y_{k-1})``, ``y_{-1} = 0`` (10-90 % rise time
    ``tau_s ln 9``, 0.11 s at the default 0.05 s). A full deflection is pushed into the gimbal's
    end stop (aimed at ``END_STOP_PUSH`` = 1.2; the lag's state stops at +-1 like the stick), so
    it reaches exactly +-1 after ``tau_s ln(1.2 / 0.2)`` (0.09 s), stays there for ``hold_s`` and
    leaves the stop as soon as it is released. A partial deflection is commanded for ``hold_s``.

    kind (see ``STICK_KINDS``), with its shape keywords and defaults:

    - "hover": sticks centred (plus ``noise_std``).
    - "roll_snap", "pitch_snap": ``count`` (2) snaps of ``amplitude`` (1.0), alternating sign from
      ``sign`` (rng: +-1), each held ``hold_s`` (0.4 s), ``gap_s`` (0.6 s) centred in between.
    - "yaw_spin": full yaw stick (``amplitude`` 1.0) of ``sign`` (rng) held ``hold_s`` (2.0 s): the
      yaw rate settles at :func:`~pipeline.sim.manual_modes.held_yaw_rate_rad_s` (Stabilized/Position) or MC_ACRO_Y_MAX.
    - "stop": full forward pitch stick (``sign`` +1; -1 backward) for ``hold_s`` (3.0 s), then
      centred: Position mode brakes hard to a stop.
    - "climb", "descend": throttle stick to +-``amplitude`` (1.0: MPC_Z_VEL_MAX_UP / _DN) for
      ``hold_s`` (2.0 s), then centred.
    - "figure_eight": pitch ``A cos(w t)``, roll ``A cos(2 w t)`` (``amplitude`` A 0.6, ``period_s``
      8.0, w = 2 pi / period) for ``loops`` (1) periods, then centred: in Position mode the
      velocity integrates to about the lemniscate ``(sin w t, sin(2 w t) / 2)`` (the stick expo
      bends it a little). ``sign`` (rng) mirrors it.

    Common keywords: ``start_s`` (rng: uniform 0.2 ... 0.6 s) when the manoeuvre begins;
    ``tau_s`` (0.05 s) the hand's time constant (0 = instantaneous); ``noise_std`` (0.0) white
    stick noise added before the lag (hand tremor). The manoeuvre must end by ``duration_s``.

    rng: numpy Generator; the same seed gives the same array. Raises ParamError (a ValueError)
    for an unknown kind or keyword, or values out of range."""
    duration, rate, n = _check_profile_call(kind, duration_s, rate_hz, rng, shape)
    # Draw every random quantity up front, in a fixed order, so keywords do not shift the stream.
    draw_start = float(rng.uniform(0.2, 0.6))
    draw_sign = 1.0 if rng.random() < 0.5 else -1.0
    start = positive_param(shape.get("start_s", draw_start), "start_s", allow_zero=True)
    tau = positive_param(shape.get("tau_s", 0.05), "tau_s", allow_zero=True)
    noise_std = positive_param(shape.get("noise_std", 0.0), "noise_std", allow_zero=True)
    sign = shape.get("sign", draw_sign if kind != "stop" else 1.0)
    if sign not in (1, -1, 1.0, -1.0):
        raise ParamError("sign", f"must be +1 or -1, got {sign!r}")
    dt = 1.0 / rate
    t = np.arange(n) * dt
    target, end = _manoeuvre_target(kind, t, start, float(sign), tau, shape)
    if end > duration + 1e-9:
        raise ParamError("duration_s", f"{kind!r} needs {end:.3f} s (start {start:.3f} s), got {duration} s")

    if noise_std > 0:
        target = target + rng.normal(0.0, noise_std, size=target.shape)
    return _hand_lag(target, 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0)


def _check_profile_call(kind: str, duration_s: float, rate_hz: float, rng: object,
                        shape: dict) -> tuple[float, float, int]:
    """:func:`stick_profile`'s arguments checked: (duration s, rate Hz, number of samples), or
    ParamError for an unknown kind or shape keyword, a duration or rate <= 0, no sample, or an
    ``rng`` that is not a numpy Generator."""
    if kind not in STICK_KINDS:
        raise ParamError("kind", f"must be one of {', '.join(STICK_KINDS)}, got {kind!r}")
    duration = positive_param(duration_s, "duration_s")
    rate = positive_param(rate_hz, "rate_hz")
    if not isinstance(rng, np.random.Generator):
        raise ParamError("rng", f"must be a numpy.random.Generator, got {type(rng).__name__}")
    n = int(math.floor(duration * rate + 1e-9))
    if n < 1:
        raise ParamError("duration_s", f"{duration} s at {rate} Hz gives no sample")
    allowed = _SHAPE_KEYS[kind] | {"start_s", "tau_s", "noise_std"}
    unknown = sorted(set(shape) - allowed)
    if unknown:
        raise ParamError("shape", f"{kind!r} takes {', '.join(sorted(allowed))}; unknown: {', '.join(unknown)}")
    return duration, rate, n


def _amplitude(shape: dict, default: float) -> float:
    """The manoeuvre's ``amplitude`` keyword (or ``default``), a fraction of full stick in (0, 1]."""
    a = bounded_param(shape.get("amplitude", default), "amplitude", 0.0, 1.0)
    if a == 0.0:
        raise ParamError("amplitude", "must be in (0, 1], got 0")
    return a


def _pulse(target: np.ndarray, t: np.ndarray, axis: int, t0: float, a: float, hold: float, reach: float) -> float:
    """Command stick ``axis`` of ``target`` (n, 4) to ``a`` from ``t0`` (s) for ``hold`` (s) at the
    sample times ``t`` (n,); a full deflection is aimed at the end stop (``END_STOP_PUSH``) and
    held ``reach`` (s) longer, the time the lag takes to get there. Returns the release time, s."""
    t_rel = t0 + (reach if abs(a) >= 1.0 else 0.0) + hold
    on = (t >= t0 - 1e-12) & (t < t_rel - 1e-12)
    target[on, axis] = np.sign(a) * (END_STOP_PUSH if abs(a) >= 1.0 else abs(a))
    return t_rel


def _manoeuvre_target(kind: str, t: np.ndarray, start: float, sign: float, tau: float,
                      shape: dict) -> tuple[np.ndarray, float]:
    """The commanded sticks of manoeuvre ``kind`` before the hand lag, (n, 4) at the sample times
    ``t`` (n,) s, from ``start`` (s) with ``sign`` +-1 and the hand's time constant ``tau`` (s);
    and the time the manoeuvre ends, s (0 for "hover")."""
    target = np.zeros((len(t), 4))
    reach = tau * math.log(END_STOP_PUSH / (END_STOP_PUSH - 1.0))
    end = 0.0  # "hover": no manoeuvre
    if kind in ("roll_snap", "pitch_snap"):
        axis = 0 if kind == "roll_snap" else 1
        a = _amplitude(shape, 1.0)
        hold = positive_param(shape.get("hold_s", 0.4), "hold_s")
        gap = positive_param(shape.get("gap_s", 0.6), "gap_s", allow_zero=True)
        count = shape.get("count", 2)
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise ParamError("count", f"must be an integer >= 1, got {count!r}")
        t0 = start
        for i in range(int(count)):
            end = _pulse(target, t, axis, t0, a * sign * (-1.0) ** i, hold, reach)
            t0 = end + gap
    elif kind == "yaw_spin":
        end = _pulse(target, t, 2, start, _amplitude(shape, 1.0) * sign,
                     positive_param(shape.get("hold_s", 2.0), "hold_s"), reach)
    elif kind == "stop":
        end = _pulse(target, t, 1, start, _amplitude(shape, 1.0) * sign,
                     positive_param(shape.get("hold_s", 3.0), "hold_s"), reach)
    elif kind in ("climb", "descend"):
        direction = 1.0 if kind == "climb" else -1.0
        end = _pulse(target, t, 3, start, _amplitude(shape, 1.0) * direction,
                     positive_param(shape.get("hold_s", 2.0), "hold_s"), reach)
    elif kind == "figure_eight":
        a = _amplitude(shape, 0.6)
        period = positive_param(shape.get("period_s", 8.0), "period_s")
        loops = positive_param(shape.get("loops", 1), "loops")
        end = start + loops * period
        on = (t >= start - 1e-12) & (t < end - 1e-12)
        w = 2.0 * math.pi / period
        tl = t[on] - start
        target[on, 1] = a * np.cos(w * tl)
        target[on, 0] = sign * a * np.cos(2.0 * w * tl)
    return target, end


def _hand_lag(target: np.ndarray, alpha: float) -> np.ndarray:
    """First-order lag towards target, (n, k) (k sticks, each from 0), the stick stopped at +-1 (its
    end stops): ``y_i = clip(y_{i-1} + alpha (target_i - y_{i-1}), -1, 1)``.

    A recursion, so a loop; it runs per stick on Python floats (the same IEEE double operations
    as numpy's, in the same order, without a numpy call per sample), which makes it several
    times faster than clipping a row array per sample."""
    out = np.empty_like(target)
    for a in range(target.shape[1]):
        if not target[:, a].any():                    # a stick left centred stays exactly at 0
            out[:, a] = 0.0
            continue
        y, col = 0.0, []
        for x in target[:, a].tolist():
            y = min(max(y + alpha * (x - y), -1.0), 1.0)
            col.append(y)
        out[:, a] = col
    return out


def stick_time_s(n: int, rate_hz: float) -> np.ndarray:
    """Sample times of a :func:`stick_profile` array, s: (n,) ``k / rate_hz``."""
    return np.arange(int(n)) / positive_param(rate_hz, "rate_hz")
