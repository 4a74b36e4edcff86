"""The flight context: causal exponential averages over the flight so far of the rate tracking
error (rate - setpoint) and of the rates' step-to-step change, in rad/s, for a whole recorded
flight at once (:func:`context_features`) and one sample at a time (:func:`compile_context`).

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

SAMPLE_RATE_HZ = 50.0       # the detector's sample rate: the grid of every flight table and stream, Hz
SAMPLE_DT_S = 1.0 / SAMPLE_RATE_HZ   # its step, s (0.02)
_EMA_BLOCK = 32             # samples per block of the vectorised exponential average (fastest here)
CONTEXT_AXES = ("roll", "pitch", "yaw")


def ema_coefficient(tau_s: float, dt_s: float = SAMPLE_DT_S) -> float:
    """a of the causal average y_t = y_{t-1} + a (x_t - y_{t-1}) with time constant tau_s (s):
    a = 1 - exp(-dt / tau)."""
    return 1.0 - math.exp(-dt_s / tau_s)


def _ema(x: np.ndarray, a: float) -> np.ndarray:
    """Causal exponential average along the rows of x (k, n) float64 (one channel per row) from a
    zero state: y_t = y_{t-1} + a (x_t - y_{t-1}), y_{-1} = 0; returns (k, n). Vectorised in
    blocks of B samples: inside a block y = M x + r^(j+1) y_carry with M[j, i] = a r^(j-i)
    (i <= j), r = 1 - a, all blocks in one matrix product; the carries from block to block,
    c_b = r^B c_{b-1} + (block b-1's end from zero), by a doubling scan (log2(n / B) steps)."""
    k, n = x.shape
    B = _EMA_BLOCK
    r = 1.0 - a
    j = np.arange(B)
    lag = j[None, :] - j[:, None]                  # MT[i, j] = M[j, i]
    MT = np.where(lag >= 0, a * r ** np.maximum(lag, 0), 0.0)
    nb = -(-n // B)
    if nb * B != n:
        x = np.concatenate([x, np.zeros((k, nb * B - n))], axis=1)
    y = (x.reshape(k * nb, B) @ MT).reshape(k, nb, B)   # y[c, b, j]: block b from a zero state
    end = y[:, :, B - 1].copy()                    # (k, nb): block ends from zero -> true ends
    f, shift = r ** B, 1
    while shift < nb and f > 1e-300:
        end[:, shift:] += f * end[:, :-shift].copy()
        f, shift = f * f, 2 * shift
    carry = np.zeros((k, nb))                      # the true average just before each block
    carry[:, 1:] = end[:, :-1]
    y += carry[:, :, None] * (r ** (j + 1))
    return y.reshape(k, nb * B)[:, :n]


def context_features(signals: np.ndarray, error_tau_s=(), noise_tau_s=(), dt_s: float = SAMPLE_DT_S) -> np.ndarray:
    """The flight context after each sample of a flight, (n, 3 (k + m)) float64, rad/s.

    signals: (n, 6) raw samples [roll, pitch, yaw rate, their setpoints] (rad/s) on the 50 Hz
    grid, the flight from its first scored (airborne) sample. For each tau in ``error_tau_s``
    (k values, s): the causal exponential average of the tracking error rate - setpoint, three
    axes; for each tau in ``noise_tau_s`` (m values): the noise level sqrt(average of the squared
    step-to-step change of the rates), three axes (the first sample's change is 0). Every
    average starts from zero at the first sample. A failed motor leaves an error the controller
    cannot remove; a window of P + 1 steps (80 ms) sees only the start of it, the averages carry
    it for seconds. Row t depends on samples 0..t only, so streaming gives the same values."""
    x = np.asarray(signals, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 6:
        raise ValueError(f"context needs (n, 6) samples of rates and setpoints, got {x.shape}")
    xt = np.ascontiguousarray(x.T)                  # channel-major (6, n)
    cols = []
    if len(error_tau_s):
        err = xt[:3] - xt[3:]
        cols += [_ema(err, ema_coefficient(float(tau), dt_s)) for tau in error_tau_s]
    if len(noise_tau_s):
        step2 = np.zeros((3, len(x)))
        step2[:, 1:] = np.diff(xt[:3], axis=1) ** 2
        cols += [np.sqrt(_ema(step2, ema_coefficient(float(tau), dt_s))) for tau in noise_tau_s]
    return np.vstack(cols).T if cols else np.zeros((len(x), 0))


def compile_context(error_a: list, noise_a: list):
    """``step(r0, r1, r2, s0, s1, s2, st) -> features``: one sample's update of the streaming
    context state ``st`` (a list: the error averages, the averaged squared rate changes, the
    previous rates and a has-previous flag) and the context (list of floats rounded to float32,
    rad/s), as :func:`context_features`. Generated as straight-line Python from the coefficients
    (floats, repr round-trips exactly) so a sample costs about two microseconds, not a loop."""
    k, m = len(error_a), len(noise_a)
    lines = ["def step(r0, r1, r2, s0, s1, s2, st):", "    e0 = r0 - s0", "    e1 = r1 - s1", "    e2 = r2 - s2"]
    out = []
    for j, a in enumerate(error_a):
        lines += [f"    v{j} = st[{j}]", f"    v{j} += {float(a)!r} * (e{j % 3} - v{j})", f"    st[{j}] = v{j}"]
        out.append(f"v{j}")
    if m:
        p = k + m                                   # st[p:p+3] previous rates, st[p+3] has-previous
        lines += [f"    if st[{p + 3}]:",
                  f"        d0 = r0 - st[{p}]", f"        d1 = r1 - st[{p + 1}]", f"        d2 = r2 - st[{p + 2}]",
                  "        d0 *= d0", "        d1 *= d1", "        d2 *= d2",
                  "    else:", "        d0 = d1 = d2 = 0.0"]
        for j, a in enumerate(noise_a):
            q = k + j
            lines += [f"    v{q} = st[{q}]", f"    v{q} += {float(a)!r} * (d{j % 3} - v{q})", f"    st[{q}] = v{q}"]
            out.append(f"sqrt(v{q})")
        lines.append(f"    st[{p}:{p + 4}] = (r0, r1, r2, 1.0)")
    lines.append("    return f32('f', (" + ", ".join(out) + (",))" if len(out) == 1 else "))") + ".tolist()")
    env = {"sqrt": math.sqrt, "f32": array}
    exec(compile("\n".join(lines) + "\n", "<hexfdi-context>", "exec"), env)
    return env["step"]


def context_names(error_tau_s=(), noise_tau_s=()) -> list[str]:
    """Names of the context columns, in order (e.g. ``roll_error_ema_0.5s``, ``yaw_noise_1s``)."""
    return ([f"{ax}_error_ema_{float(t):g}s" for t in error_tau_s for ax in CONTEXT_AXES]
            + [f"{ax}_noise_{float(t):g}s" for t in noise_tau_s for ax in CONTEXT_AXES])
