"""The state-forecasting LSTM (REFERENCE.md section 1): one LSTM layer, a dense projection to the
six signals, trained seq2seq on next-step prediction with MSE.

Inputs are normalised windows ``X`` of shape (n, L, 6) (L = P + 1 steps of
[roll_rate, pitch_rate, yaw_rate, roll_rate_sp, pitch_rate_sp, yaw_rate_sp]) and the step after
each window ``X_next`` (n, 6). The training target of step j is step j + 1, so the target sequence
is ``X[:, 1:]`` followed by ``X_next``.

After training the network is frozen; :meth:`LstmForecaster.encode` runs a window from a zero
state and returns the final hidden state ``h_{P+1}`` (n, hidden_size), the detector's feature.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted
from torch import nn
from tqdm import tqdm

from pipeline.common.errors import ParamError


class ForecastNet(nn.Module):
    """LSTM(6 -> H, one layer) + Linear(H -> 6) applied at every step."""

    def __init__(self, n_inputs: int = 6, hidden_size: int = 256):
        super().__init__()
        self.lstm = nn.LSTM(n_inputs, hidden_size, num_layers=1, batch_first=True)
        self.head = nn.Linear(hidden_size, n_inputs)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, L, 6) -> (next-step predictions (B, L, 6), final hidden state (B, H))."""
        out, (h, _) = self.lstm(x)
        return self.head(out), h[-1]


class LstmForecaster(BaseEstimator):
    """scikit-learn estimator: ``fit(X, X_next, groups)``, ``predict(X)``, ``encode(X)``.

    Parameters (params.yaml ``pretrain``), stored as given; :meth:`check_params` (called by
    ``fit``) validates them and raises :class:`ParamError` naming ``pretrain.<key>``:
    hidden_size (LSTM units H), lr (Adam), batch_size, max_epochs, patience (early stopping on
    the validation loss), val_fraction (of the training flights, chosen by ``groups`` so no
    flight is on both sides), seed, threads (torch CPU threads), min_delta (the validation MSE
    improvement, in normalised units squared, that resets the patience).

    Fitted attributes: ``net_`` (the frozen :class:`ForecastNet`), ``history_`` (one dict per
    epoch: epoch, train_loss, val_loss, seconds), ``best_val_loss_`` (validation MSE of the kept
    weights, normalised units squared) and ``n_inputs_`` (signals per step, d). ``predict``,
    ``encode``, ``save`` and ``n_parameters`` raise ``NotFittedError`` before ``fit``.
    """

    def __init__(self, hidden_size: int = 256, lr: float = 2e-4, batch_size: int = 8, max_epochs: int = 30,
                 patience: int = 5, val_fraction: float = 0.15, seed: int = 0, threads: int = 1,
                 min_delta: float = 0.0):
        self.hidden_size = hidden_size
        self.lr = lr
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.val_fraction = val_fraction
        self.seed = seed
        self.threads = threads
        self.min_delta = min_delta

    def _settings(self) -> dict[str, Any]:
        """The parameters as ``fit`` uses them (ints and floats); ParamError naming
        ``pretrain.<key>`` for one that is not a number or is out of range."""
        casts = {"hidden_size": int, "lr": float, "batch_size": int, "max_epochs": int, "patience": int,
                 "val_fraction": float, "seed": int, "threads": int, "min_delta": float}
        out: dict[str, Any] = {}
        for name, cast in casts.items():
            value = getattr(self, name)
            try:
                out[name] = cast(value)
            except (TypeError, ValueError) as exc:
                raise ParamError(f"pretrain.{name}", f"must be a number, got {value!r}") from exc
        for name in ("hidden_size", "batch_size", "max_epochs", "threads"):
            if out[name] < 1:
                raise ParamError(f"pretrain.{name}", f"must be >= 1, got {out[name]}")
        if not out["lr"] > 0:
            raise ParamError("pretrain.lr", f"must be > 0, got {out['lr']}")
        if not 0.0 <= out["val_fraction"] < 1.0:
            raise ParamError("pretrain.val_fraction", f"must be in [0, 1), got {out['val_fraction']}")
        return out

    def check_params(self) -> None:
        """Raise :class:`ParamError` naming ``pretrain.<key>`` for an invalid parameter (``fit``
        calls it first; :func:`pipeline.common.params.build` calls it on construction)."""
        self._settings()

    # ------------------------------------------------------------------ training
    def fit(self, X: np.ndarray, X_next: np.ndarray, groups: np.ndarray | None = None,
            progress: bool | None = None, on_epoch=None) -> "LstmForecaster":
        """Train on windows X (n, L, 6) with next steps X_next (n, 6); ``groups`` (n,) flight ids.

        ``on_epoch(record)`` is called after each epoch with its history record. The parameters
        are checked first (:meth:`check_params`)."""
        s = self._settings()
        X = np.asarray(X, dtype=np.float32)
        X_next = np.asarray(X_next, dtype=np.float32)
        if X.ndim != 3 or X_next.shape != (X.shape[0], X.shape[2]):
            raise ValueError(f"X must be (n, L, d) and X_next (n, d); got {X.shape} and {X_next.shape}")
        torch.set_num_threads(s["threads"])
        torch.manual_seed(s["seed"])
        rng = np.random.default_rng(s["seed"])
        Y = np.concatenate([X[:, 1:], X_next[:, None, :]], axis=1)
        n = len(X)
        if groups is None:
            groups = np.arange(n)
        ids = np.unique(groups)
        n_val = int(round(s["val_fraction"] * len(ids))) if len(ids) > 1 else 0
        val_ids = rng.choice(ids, size=n_val, replace=False) if n_val else np.array([], dtype=ids.dtype)
        is_val = np.isin(groups, val_ids)
        tr, va = np.flatnonzero(~is_val), np.flatnonzero(is_val)
        net = ForecastNet(X.shape[2], s["hidden_size"])
        opt = torch.optim.Adam(net.parameters(), lr=s["lr"])
        loss_fn = nn.MSELoss()
        Xt, Yt = torch.from_numpy(X), torch.from_numpy(Y)
        best, best_state, bad = math.inf, None, 0
        history: list[dict] = []
        bar = tqdm(range(s["max_epochs"]), desc="pretrain", unit="epoch", disable=None if progress is None else not progress)
        for epoch in bar:
            t0 = time.perf_counter()
            net.train()
            order = tr[rng.permutation(len(tr))]
            total, count = 0.0, 0
            for i in range(0, len(order), s["batch_size"]):
                idx = torch.from_numpy(order[i:i + s["batch_size"]])
                pred, _ = net(Xt[idx])
                loss = loss_fn(pred, Yt[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
                count += len(idx)
            train_loss = total / max(count, 1)
            val_loss = self._loss(net, Xt, Yt, va) if len(va) else train_loss
            history.append({"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss,
                                  "seconds": time.perf_counter() - t0})
            bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}")
            if on_epoch is not None:
                on_epoch(history[-1])
            if val_loss < best - s["min_delta"]:
                best, bad = val_loss, 0
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            else:
                bad += 1
                if bad >= s["patience"]:
                    break
        if best_state is not None:
            net.load_state_dict(best_state)
        net.eval()
        for p in net.parameters():
            p.requires_grad_(False)
        self.net_ = net
        self.n_inputs_ = int(X.shape[2])
        self.history_ = history
        self.best_val_loss_ = best
        return self

    @staticmethod
    def _loss(net: ForecastNet, Xt: torch.Tensor, Yt: torch.Tensor, idx: np.ndarray, chunk: int = 8192) -> float:
        net.eval()
        total = 0.0
        with torch.no_grad():
            for i in range(0, len(idx), chunk):
                j = torch.from_numpy(idx[i:i + chunk])
                pred, _ = net(Xt[j])
                total += float(((pred - Yt[j]) ** 2).mean()) * len(j)
        return total / len(idx)

    # ------------------------------------------------------------------ inference
    def _net(self) -> ForecastNet:
        check_is_fitted(self, "net_")
        return self.net_

    def _windows(self, X: np.ndarray) -> np.ndarray:
        """X as float32 windows (n, L, d) with the fitted d; ValueError for another shape."""
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 3 or X.shape[2] != self.n_inputs_:
            raise ValueError(f"X must be windows of shape (n, L, d) with d = {self.n_inputs_}, got shape {X.shape}")
        return X

    def encode(self, X: np.ndarray, chunk: int = 8192) -> np.ndarray:
        """Final hidden state h_{P+1} (n, hidden_size) of each window, run from a zero state."""
        net = self._net()
        X = self._windows(X)
        out = np.empty((len(X), net.lstm.hidden_size), dtype=np.float32)
        with torch.no_grad():
            for i in range(0, len(X), chunk):
                _, h = net(torch.from_numpy(X[i:i + chunk]))
                out[i:i + chunk] = h.numpy()
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Next-step predictions for every step of each window, (n, L, 6)."""
        net = self._net()
        with torch.no_grad():
            pred, _ = net(torch.from_numpy(self._windows(X)))
        return pred.numpy()

    def n_parameters(self) -> int:
        """Trainable weights of the fitted network: the LSTM layer and its projection head."""
        return int(sum(p.numel() for p in self._net().parameters()))

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> None:
        """Write ``<path>/forecaster.pt`` (state dict) and ``<path>/forecaster.json`` (the
        parameters as ``fit`` used them, the number of inputs, the history without its wall-clock
        ``seconds``: a retrain with the same params and seeds writes the same bytes, so DVC and the
        tracking gate see the same model)."""
        net = self._net()
        p = Path(path)
        p.mkdir(parents=True, exist_ok=True)
        torch.save(net.state_dict(), p / "forecaster.pt")
        (p / "forecaster.json").write_text(json.dumps({"params": self._settings(), "n_inputs": net.head.out_features,
                                                       "history": [{k: v for k, v in r.items() if k != "seconds"}
                                                                   for r in self.history_]}, indent=2))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LstmForecaster":
        """The fitted forecaster :meth:`save` wrote to ``path``; ``best_val_loss_`` is replayed
        from the saved history (the early-stopping rule of ``fit``)."""
        p = Path(path)
        info = json.loads((p / "forecaster.json").read_text())
        self = cls(**info["params"])
        s = self._settings()
        net = ForecastNet(info["n_inputs"], s["hidden_size"])
        net.load_state_dict(torch.load(p / "forecaster.pt", weights_only=True))
        net.eval()
        for prm in net.parameters():
            prm.requires_grad_(False)
        self.net_ = net
        self.n_inputs_ = int(info["n_inputs"])
        self.history_ = info.get("history", [])
        best = math.inf
        for record in self.history_:
            if record["val_loss"] < best - s["min_delta"]:
                best = record["val_loss"]
        self.best_val_loss_ = best
        return self
