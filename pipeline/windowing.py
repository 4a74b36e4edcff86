"""Split flights, cut windows, normalise: pure functions from the flight table to arrays.

A window is P + 1 consecutive 50 Hz steps ``X_{T-P} .. X_T`` of the six signals; its label is
the label of its last step ``Y_T`` (REFERENCE.md section 1). Splits are by flight, never by
window, stratified by fault motor. The normaliser (per-channel mean and std, rad/s) is fitted on
the training flights only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.errors import ParamError
from pipeline.sources.table import SIGNALS, UNKNOWN_LABEL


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
    X_next (n, 6) the step after the window (zeros where none); has_next (n,) bool.
    """

    X: np.ndarray
    y: np.ndarray
    flight: np.ndarray
    t: np.ndarray
    step: np.ndarray
    X_next: np.ndarray
    has_next: np.ndarray

    def __len__(self) -> int:
        return len(self.y)

    def to_npz_dict(self, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}_{k}": getattr(self, k) for k in ("X", "y", "flight", "t", "step", "X_next", "has_next")}

    @staticmethod
    def from_npz(data, prefix: str) -> "Windows":
        return Windows(*(data[f"{prefix}_{k}"] for k in ("X", "y", "flight", "t", "step", "X_next", "has_next")))

    def subset(self, mask: np.ndarray) -> "Windows":
        return Windows(self.X[mask], self.y[mask], self.flight[mask], self.t[mask], self.step[mask],
                       self.X_next[mask], self.has_next[mask])


def make_windows(table: pd.DataFrame, flight_ids, P: int = 3) -> Windows:
    """All windows (stride 1) of the given flights, in flight-id then time order."""
    if P < 0:
        raise ParamError("window.P", f"must be >= 0, got {P}")
    L = P + 1
    wanted = sorted(set(map(str, flight_ids)))
    parts = {k: [] for k in ("X", "y", "flight", "t", "step", "X_next", "has_next")}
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
    if not parts["X"]:
        return Windows(np.zeros((0, L, len(SIGNALS)), np.float32), np.zeros(0, np.int8), np.zeros(0, "<U1"),
                       np.zeros(0), np.zeros(0, np.int64), np.zeros((0, len(SIGNALS)), np.float32), np.zeros(0, bool))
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
    return Windows(norm.transform(w.X), w.y, w.flight, w.t, w.step, norm.transform(w.X_next), w.has_next)
