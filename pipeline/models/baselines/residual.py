"""The physics baseline: rate tracking residuals matched to each motor's torque signature from the
airframe geometry; thresholds are all it fits."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from sklearn.utils.validation import check_is_fitted

from pipeline.common.errors import ParamError
from pipeline.models.baselines.base import N_CHANNELS, _Baseline, _check_y, _positive, as_windows


def motor_signatures(rotor_xy_m, spin, k_moment: float, inertia_kgm2) -> np.ndarray:
    """(N, 3) unit vectors: direction of the change in body angular acceleration (FRD) when
    motor i loses thrust dT > 0. Thrust acts along -z at (x_i, y_i); the torque change is
    (+y_i, -x_i, +spin_i * k_moment) * dT (spin +1 = CW seen from above), divided by the
    principal inertia. For the hexa-x this is REFERENCE.md Table 1.2."""
    xy = np.asarray(rotor_xy_m, dtype=np.float64).reshape(-1, 2)
    s = np.asarray(spin, dtype=np.float64).reshape(-1)
    J = np.asarray(inertia_kgm2, dtype=np.float64).reshape(3)
    sig = np.stack([xy[:, 1], -xy[:, 0], s * float(k_moment)], axis=1) / J[None, :]
    return sig / np.linalg.norm(sig, axis=1, keepdims=True)


class RateResidualBaseline(_Baseline):
    """Physics baseline (none of the thesis's models): rate tracking residuals matched to each
    motor's torque signature. It needs no training beyond its thresholds.

    1. De-normalise the window with ``mean``/``std`` (6,) and take the rate tracking error
       e = rate - setpoint (rad/s), (L, 3) per window.
    2. Detect: a fault is flagged when, on any axis a, |e_a| at the window's last step exceeds
       ``threshold_scale`` x thr_a, where thr_a is the ``threshold_quantile`` quantile of |e_a|
       over the healthy (y == 0) training windows (fit sets only these three numbers).
    3. Isolate: the motor whose signature (:func:`motor_signatures`: torque change
       (+y_i, -x_i, +s_i k_moment) / inertia) has the largest cosine similarity with the
       error vector ``score_on``: "latest" (e at the last step, the default: the error a stop
       leaves builds up in the signature direction and stays there while the controller
       saturates) or "change" (e_last - e_first over the window; removes a steady tracking bias
       but fades once the error saturates).

    Geometry comes in as plain lists so get_params/clone work: ``rotor_xy_m`` (N, 2) m,
    ``spin`` (N,) +1 CW, ``k_moment`` (rotor yaw moment per N of thrust), ``inertia_kgm2`` (3,).
    :meth:`from_airframe` fills them from an :class:`~pipeline.sim.airframes.Airframe`.

    classes_ is always 0..N (it can name any motor, seen in training or not). predict_proba is
    one-hot of the decision (a hard rule, so log-loss style metrics are not meaningful for it);
    :meth:`scores` gives the soft quantities (exceedance ratio and cosine per motor).
    sample_weight is accepted and ignored. n_parameters(): 3 (the fitted per-axis thresholds).
    """

    name = "rate_residual"

    def __init__(self, mean: Sequence[float] | None = None, std: Sequence[float] | None = None,
                 rotor_xy_m: Sequence[Sequence[float]] | None = None, spin: Sequence[float] | None = None,
                 k_moment: float = 0.06, inertia_kgm2: Sequence[float] | None = None,
                 threshold_quantile: float = 0.999, threshold_scale: float = 1.5, score_on: str = "latest",
                 inputs: str = "rates_and_setpoints"):
        self.mean = mean
        self.std = std
        self.inputs = inputs
        self.rotor_xy_m = rotor_xy_m
        self.spin = spin
        self.k_moment = k_moment
        self.inertia_kgm2 = inertia_kgm2
        self.threshold_quantile = threshold_quantile
        self.threshold_scale = threshold_scale
        self.score_on = score_on

    @classmethod
    def from_airframe(cls, airframe, mean: Sequence[float], std: Sequence[float], **kwargs) -> "RateResidualBaseline":
        return cls(mean=[float(v) for v in mean], std=[float(v) for v in std],
                   rotor_xy_m=np.asarray(airframe.rotor_xy_m, dtype=float).tolist(),
                   spin=np.asarray(airframe.spin, dtype=float).tolist(), k_moment=float(airframe.k_moment),
                   inertia_kgm2=np.asarray(airframe.inertia_kgm2, dtype=float).tolist(), **kwargs)

    def check_params(self) -> None:
        p = self._prefix()
        for key in ("mean", "std"):
            v = getattr(self, key)
            if v is None or np.asarray(v, dtype=float).shape != (N_CHANNELS,):
                raise ParamError(f"{p}.{key}", f"needs the {N_CHANNELS} per-channel normalisation values, got {v!r}")
        if not np.all(np.asarray(self.std, dtype=float) > 0):
            raise ParamError(f"{p}.std", f"must be > 0, got {self.std!r}")
        xy = np.asarray(self.rotor_xy_m if self.rotor_xy_m is not None else [], dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
            raise ParamError(f"{p}.rotor_xy_m", f"needs (N, 2) rotor positions (m), N >= 3, got {self.rotor_xy_m!r}")
        s = np.asarray(self.spin if self.spin is not None else [], dtype=float)
        if s.shape != (len(xy),) or not np.all(np.abs(s) == 1):
            raise ParamError(f"{p}.spin", f"needs {len(xy)} values +1 (CW) / -1 (CCW), got {self.spin!r}")
        J = np.asarray(self.inertia_kgm2 if self.inertia_kgm2 is not None else [], dtype=float)
        if J.shape != (3,) or not np.all(J > 0):
            raise ParamError(f"{p}.inertia_kgm2", f"needs three positive moments of inertia, got {self.inertia_kgm2!r}")
        _positive(p, "k_moment", self.k_moment)
        if not (isinstance(self.threshold_quantile, (int, float)) and 0 < self.threshold_quantile <= 1):
            raise ParamError(f"{p}.threshold_quantile", f"must be in (0, 1], got {self.threshold_quantile!r}")
        _positive(p, "threshold_scale", self.threshold_scale)
        if self.score_on not in ("latest", "change"):
            raise ParamError(f"{p}.score_on", f"must be 'latest' or 'change', got {self.score_on!r}")
        if self.inputs not in ("rates_and_setpoints", "rate_errors"):
            raise ParamError(f"{p}.inputs", f"must be 'rates_and_setpoints' or 'rate_errors' (window.inputs), "
                                            f"got {self.inputs!r}")

    @property
    def n_motors(self) -> int:
        return len(self.spin)

    def tracking_error(self, X) -> np.ndarray:
        """e = rate - setpoint in rad/s, (n, L, 3), from normalised windows of the model's channels
        (``inputs``: rates and setpoints, or rates and their errors)."""
        X = as_windows(X)
        if X.shape[2] != N_CHANNELS:
            raise ValueError(f"rate_residual needs the {N_CHANNELS} channels, got {X.shape[2]}")
        raw = X.astype(np.float64) * np.asarray(self.std, dtype=np.float64) + np.asarray(self.mean, dtype=np.float64)
        if self.inputs == "rate_errors":
            return raw[:, :, 3:]
        return raw[:, :, :3] - raw[:, :, 3:]

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        X = as_windows(X)
        y, _ = _check_y(X, y, sample_weight)
        healthy = y == 0
        if not healthy.any():
            raise ValueError("rate_residual sets its thresholds on healthy windows; y has no class 0")
        e = self.tracking_error(X[healthy])
        thr = np.quantile(np.abs(e[:, -1, :]), float(self.threshold_quantile), axis=0)
        self.thresholds_rad_s_ = float(self.threshold_scale) * np.maximum(thr, 1e-6)
        self.signatures_ = motor_signatures(self.rotor_xy_m, self.spin, self.k_moment, self.inertia_kgm2)
        self.classes_ = np.arange(self.n_motors + 1)
        return self

    def scores(self, X) -> tuple[np.ndarray, np.ndarray]:
        """(exceedance (n,): max over axes of |e_a| / thr_a at the last step, > 1 means fault;
        cosine (n, N): similarity of the scored error vector with each motor's signature)."""
        check_is_fitted(self)
        e = self.tracking_error(X)
        exceed = np.max(np.abs(e[:, -1, :]) / self.thresholds_rad_s_, axis=1)
        v = e[:, -1, :] if self.score_on == "latest" else e[:, -1, :] - e[:, 0, :]
        cos = v @ self.signatures_.T / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        return exceed, cos

    def predict(self, X):
        exceed, cos = self.scores(X)
        return np.where(exceed > 1.0, np.argmax(cos, axis=1) + 1, 0).astype(np.int64)

    def predict_proba(self, X):
        pred = self.predict(X)
        out = np.zeros((len(pred), self.n_motors + 1))
        out[np.arange(len(pred)), pred] = 1.0
        return out

    def n_parameters(self):
        t = getattr(self, "thresholds_rad_s_", None)
        return None if t is None else int(t.size)
