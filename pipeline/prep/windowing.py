"""Split flights, cut windows, normalise: pure functions from the flight table to arrays.

A window is P + 1 consecutive 50 Hz steps ``X_{T-P} .. X_T`` of the six signals; its label is
the label of its last step ``Y_T`` (REFERENCE.md section 1). Splits are by flight, never by
window, stratified by fault motor. The normaliser (per-channel mean and std, rad/s) is fitted on
the training flights only. A window can also carry its flight's context at its last step
(:class:`Context`: causal averages over the flight so far, computed on the raw signals).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import pandas as pd

from hexfdi_runtime import context_features, context_names
from pipeline.common.errors import ParamError
from pipeline.sources.table import SIGNALS, UNKNOWN_LABEL


@dataclass(frozen=True)
class Context:
    """The flight context a window carries (:func:`hexfdi_runtime.context_features`): for each
    time constant in ``error_tau_s`` (s) the causal exponential average of the rate tracking
    error (rate - setpoint, rad/s, three axes), for each in ``noise_tau_s`` the rates' noise
    level (rad/s, three axes). Both empty: no context, the thesis's features [h | X_T]."""

    error_tau_s: tuple = ()
    noise_tau_s: tuple = ()

    @staticmethod
    def from_params(p: Mapping[str, Any] | None, where: str = "window.context") -> "Context":
        p = dict(p or {})
        unknown = set(p) - {"error_tau_s", "noise_tau_s"}
        if unknown:
            raise ParamError(where, f"unknown keys {sorted(unknown)}; use error_tau_s, noise_tau_s")
        out = {}
        for key in ("error_tau_s", "noise_tau_s"):
            v = p.get(key) or []
            if not isinstance(v, (list, tuple)) or not all(
                    isinstance(t, (int, float)) and not isinstance(t, bool) and np.isfinite(t) and t > 0 for t in v):
                raise ParamError(f"{where}.{key}", f"must be a list of time constants > 0 s, got {v!r}")
            out[key] = tuple(float(t) for t in v)
        return Context(**out)

    @property
    def names(self) -> list[str]:
        return context_names(self.error_tau_s, self.noise_tau_s)

    @property
    def n_features(self) -> int:
        return len(self.names)

    def features(self, signals: np.ndarray) -> np.ndarray:
        """(n, n_features) float32 after each raw sample (n, 6) of one flight, rad/s."""
        return context_features(signals, self.error_tau_s, self.noise_tau_s).astype(np.float32)

    def to_dict(self) -> dict:
        return {"error_tau_s": list(self.error_tau_s), "noise_tau_s": list(self.noise_tau_s)}

    @staticmethod
    def of_norm(info: Mapping[str, Any]) -> "Context":
        """The context recorded in a norm.json (files from before contexts: none)."""
        return Context.from_params(info.get("context"), "norm.json context")


def split_flights(meta: pd.DataFrame, test_fraction: float = 0.3, seed: int = 0) -> dict[str, str]:
    """flight_id -> "train" | "test" | "unlabelled".

    Labelled flights are split per fault motor (stratified): in each group, a seeded shuffle and
    round(test_fraction * n) flights go to test (at least one when the group has two or more).
    Flights with unknown labels (fault_motor NaN or -1) are "unlabelled": scored, never trained on.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ParamError("window.test_fraction", f"must be in (0, 1), got {test_fraction}")
    rng = np.random.default_rng(seed)
    fm = pd.to_numeric(meta["fault_motor"], errors="coerce")
    out: dict[str, str] = {}
    ids = meta["flight_id"].astype(str).to_numpy()
    unknown = fm.isna().to_numpy() | (fm.to_numpy() == UNKNOWN_LABEL)
    for fid in ids[unknown]:
        out[fid] = "unlabelled"
    known = meta.loc[~unknown].assign(_fm=fm[~unknown].astype(int))
    for motor in sorted(known["_fm"].unique()):
        group = np.sort(known.loc[known["_fm"] == motor, "flight_id"].astype(str).to_numpy())
        order = group[rng.permutation(len(group))]
        n_test = int(round(test_fraction * len(group)))
        if len(group) >= 2:
            n_test = min(max(n_test, 1), len(group) - 1)
        else:
            n_test = 0
        for i, fid in enumerate(order):
            out[fid] = "test" if i < n_test else "train"
    return out


@dataclass
class Windows:
    """Windows of one split.

    X (n, P+1, 6) float32; y (n,) int8 label of the last step; flight (n,) flight ids;
    t (n,) float64 time of the last step (s); step (n,) index of the last step in its flight;
    X_next (n, 6) the step after the window (zeros where none); has_next (n,) bool;
    C (n, c) float32 the flight context at the last step (:class:`Context`; (n, 0) without one).
    """

    X: np.ndarray
    y: np.ndarray
    flight: np.ndarray
    t: np.ndarray
    step: np.ndarray
    X_next: np.ndarray
    has_next: np.ndarray
    C: np.ndarray = field(default=None)

    def __post_init__(self):
        if self.C is None:
            self.C = np.zeros((len(self.y), 0), np.float32)

    def __len__(self) -> int:
        return len(self.y)

    def to_npz_dict(self, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}_{k}": getattr(self, k) for k in _FIELDS}

    @staticmethod
    def from_npz(data, prefix: str) -> "Windows":
        """Windows saved by :meth:`to_npz_dict` (files without a context get C of shape (n, 0))."""
        return Windows(*(data[f"{prefix}_{k}"] for k in _FIELDS[:-1]),
                       C=data[f"{prefix}_C"] if f"{prefix}_C" in data else None)

    def subset(self, mask: np.ndarray) -> "Windows":
        return Windows(*(getattr(self, k)[mask] for k in _FIELDS))


_FIELDS = ("X", "y", "flight", "t", "step", "X_next", "has_next", "C")


def make_windows(table: pd.DataFrame, flight_ids, P: int = 3, context: Context | None = None) -> Windows:
    """All windows (stride 1) of the given flights, in flight-id then time order; with a
    ``context``, each window's C is its flight's context (from the flight's first row) at its
    last step."""
    if P < 0:
        raise ParamError("window.P", f"must be >= 0, got {P}")
    L = P + 1
    ctx = context or Context()
    wanted = sorted(set(map(str, flight_ids)))
    parts = {k: [] for k in _FIELDS}
    grouped = {str(k): g for k, g in table.groupby("flight_id", sort=False)}
    for fid in wanted:
        g = grouped.get(fid)
        if g is None or len(g) < L:
            continue
        g = g.sort_values("t")
        sig = g[SIGNALS].to_numpy(dtype=np.float32)
        n = len(sig) - L + 1
        idx = np.arange(n)[:, None] + np.arange(L)[None, :]
        parts["X"].append(sig[idx])
        parts["y"].append(g["label"].to_numpy(dtype=np.int8)[L - 1:])
        parts["flight"].append(np.full(n, fid))
        parts["t"].append(g["t"].to_numpy(dtype=np.float64)[L - 1:])
        parts["step"].append(np.arange(L - 1, len(sig)))
        nxt = np.zeros((n, sig.shape[1]), dtype=np.float32)
        nxt[:-1] = sig[L:]
        has = np.ones(n, dtype=bool)
        has[-1] = False
        parts["X_next"].append(nxt)
        parts["has_next"].append(has)
        parts["C"].append(ctx.features(sig)[L - 1:])
    if not parts["X"]:
        return Windows(np.zeros((0, L, len(SIGNALS)), np.float32), np.zeros(0, np.int8), np.zeros(0, "<U1"),
                       np.zeros(0), np.zeros(0, np.int64), np.zeros((0, len(SIGNALS)), np.float32), np.zeros(0, bool),
                       np.zeros((0, ctx.n_features), np.float32))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    cat["flight"] = cat["flight"].astype(str)
    return Windows(**cat)


INPUTS = ("rates_and_setpoints", "rate_errors")
"""What the model sees of the six signals [roll, pitch, yaw rate, their setpoints] (rad/s):
``rates_and_setpoints`` as logged (the thesis), or ``rate_errors``: the three rates and the three
tracking errors rate - setpoint (a failed motor shows as an error the controller cannot remove,
whatever the manoeuvre that set the setpoint)."""


def check_inputs(inputs: str, where: str = "window.inputs") -> str:
    if inputs not in INPUTS:
        raise ParamError(where, f"must be one of {list(INPUTS)}, got {inputs!r}")
    return inputs


def input_channels(inputs: str) -> list[str]:
    """Names of the model's six input channels for ``inputs``."""
    check_inputs(inputs)
    return list(SIGNALS) if inputs == "rates_and_setpoints" else SIGNALS[:3] + [f"{c}_error" for c in SIGNALS[:3]]


def to_inputs(X: np.ndarray, inputs: str) -> np.ndarray:
    """The model's channels from raw signals X (..., 6) rad/s, float64: a copy."""
    out = np.array(X, dtype=np.float64)
    if check_inputs(inputs) == "rate_errors":
        out[..., 3:] = out[..., :3] - out[..., 3:]
    return out


def from_inputs(X: np.ndarray, inputs: str) -> np.ndarray:
    """Raw signals (..., 6) rad/s, float64, from the model's channels: the inverse of
    :func:`to_inputs`, which is its own inverse (r - (r - sp) = sp)."""
    return to_inputs(X, inputs)


@dataclass
class Normalizer:
    """The model's input channels (:data:`INPUTS`) from raw signals, then per-channel
    standardisation x' = (x - mean) / std fitted on the training windows (rad/s)."""

    mean: np.ndarray
    std: np.ndarray
    inputs: str = "rates_and_setpoints"

    @staticmethod
    def fit(X: np.ndarray, eps: float = 1e-6, inputs: str = "rates_and_setpoints") -> "Normalizer":
        flat = to_inputs(X, inputs).reshape(-1, X.shape[-1])
        if len(flat) == 0:
            raise ValueError("cannot fit the normaliser on zero training windows")
        return Normalizer(flat.mean(axis=0), np.maximum(flat.std(axis=0), eps), inputs)

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Raw windows (..., 6) rad/s -> normalised model inputs, float32 (computed in float64)."""
        return ((to_inputs(X, self.inputs) - self.mean) / self.std).astype(np.float32)

    def inverse(self, X: np.ndarray) -> np.ndarray:
        """Normalised model inputs -> raw signals (..., 6) rad/s, float32."""
        return from_inputs(np.asarray(X, dtype=np.float64) * self.std + self.mean, self.inputs).astype(np.float32)

    def to_dict(self) -> dict:
        return {"channels": input_channels(self.inputs), "signals": list(SIGNALS), "inputs": self.inputs,
                "mean": self.mean.tolist(), "std": self.std.tolist()}

    @staticmethod
    def from_dict(d: dict) -> "Normalizer":
        return Normalizer(np.asarray(d["mean"], dtype=np.float64), np.asarray(d["std"], dtype=np.float64),
                          check_inputs(str(d.get("inputs", "rates_and_setpoints")), "norm.json inputs"))


def normalize_windows(w: Windows, norm: Normalizer) -> Windows:
    """The windows with normalised X and X_next (the context stays in rad/s: the forest is scale-free)."""
    return Windows(norm.transform(w.X), w.y, w.flight, w.t, w.step, norm.transform(w.X_next), w.has_next, w.C)
