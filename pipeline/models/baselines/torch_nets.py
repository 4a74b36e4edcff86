"""The torch baselines: the thesis's MLP on the flattened window and its LSTM classifier (a linear
head on the frozen pre-trained forecaster's final hidden state), with the weighted cross-entropy /
Adam training loop they share."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from sklearn.base import clone
from sklearn.utils.validation import check_is_fitted
from torch import nn

from pipeline.common.errors import ParamError
from pipeline.models.baselines.base import _Baseline, _check_y, _positive, as_windows, flatten_windows


def _class_index(classes: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.searchsorted(classes, y).astype(np.int64)


def _train_torch(net: nn.Module, F: np.ndarray, yi: np.ndarray, sample_weight: np.ndarray | None, *, lr: float,
                 batch_size: int, epochs: int, seed: int, weight_decay: float = 0.0) -> list[dict]:
    """Adam on cross-entropy weighted by sample_weight (normalised to mean 1 over the training
    set, so the weights change the balance, not the step size). Shuffles with a seeded numpy rng;
    batches of one window are skipped (BatchNorm needs two). Returns the per-epoch losses."""
    n = len(F)
    w = np.ones(n, dtype=np.float32) if sample_weight is None else (sample_weight / sample_weight.mean()).astype(np.float32)
    Ft, yt, wt = torch.from_numpy(F), torch.from_numpy(yi), torch.from_numpy(w)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    loss_fn = nn.CrossEntropyLoss(reduction="none")
    rng = np.random.default_rng(seed)
    history = []
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(n)
        total, count = 0.0, 0
        for i in range(0, n, batch_size):
            idx = torch.from_numpy(order[i:i + batch_size])
            if len(idx) < 2:
                continue
            loss = (loss_fn(net(Ft[idx]), yt[idx]) * wt[idx]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        history.append({"epoch": epoch + 1, "train_loss": total / max(count, 1)})
    net.eval()
    return history


def _torch_proba(net: nn.Module, F: np.ndarray, n_classes: int, chunk: int = 8192) -> np.ndarray:
    out = [np.zeros((0, n_classes))]
    with torch.no_grad():
        for i in range(0, len(F), chunk):
            out.append(torch.softmax(net(torch.from_numpy(F[i:i + chunk])), dim=1).double().numpy())
    return np.concatenate(out)


def _check_torch(prefix: str, est) -> None:
    _positive(prefix, "lr", est.lr)
    _positive(prefix, "batch_size", est.batch_size, integer=True)
    _positive(prefix, "epochs", est.epochs, integer=True)
    _positive(prefix, "threads", est.threads, integer=True)


class MlpNet(nn.Module):
    """Flattened window -> [Linear + BatchNorm1d + ReLU] per hidden width -> Linear to classes."""

    def __init__(self, n_inputs: int, hidden: Sequence[int], n_classes: int):
        super().__init__()
        layers: list[nn.Module] = []
        width = n_inputs
        for h in hidden:
            layers += [nn.Linear(width, int(h)), nn.BatchNorm1d(int(h)), nn.ReLU()]
            width = int(h)
        layers.append(nn.Linear(width, n_classes))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)


# --------------------------------------------------------------------------- MLP
class MlpBaseline(_Baseline):
    """The thesis's MLP: Linear 256-128-128-64, each followed by BatchNorm1d and ReLU, then a
    Linear to the classes, on the flattened window. Cross-entropy weighted by sample_weight, Adam.

    hidden: widths. lr, batch_size, epochs, weight_decay: training. seed: torch.manual_seed and
    the shuffling rng. threads: torch.set_num_threads (set in fit; same seed and threads give
    the same model). n_parameters(): trainable weights (BatchNorm's affine included).
    """

    name = "mlp"

    def __init__(self, hidden: Sequence[int] = (256, 128, 128, 64), lr: float = 1e-3, batch_size: int = 256,
                 epochs: int = 20, weight_decay: float = 0.0, seed: int = 0, threads: int = 1):
        self.hidden = hidden
        self.lr = lr
        self.batch_size = batch_size
        self.epochs = epochs
        self.weight_decay = weight_decay
        self.seed = seed
        self.threads = threads

    def check_params(self) -> None:
        p = self._prefix()
        _check_torch(p, self)
        h = self.hidden
        if isinstance(h, (str, bytes)) or not hasattr(h, "__len__") or len(h) == 0:
            raise ParamError(f"{p}.hidden", f"must be a non-empty list of layer widths, got {h!r}")
        for v in h:
            _positive(p, "hidden", v, integer=True)
        if not (isinstance(self.weight_decay, (int, float)) and self.weight_decay >= 0):
            raise ParamError(f"{p}.weight_decay", f"must be a number >= 0, got {self.weight_decay!r}")

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        F = flatten_windows(X)
        y, sample_weight = _check_y(F, y, sample_weight)
        torch.set_num_threads(int(self.threads))
        torch.manual_seed(int(self.seed))
        self.classes_ = np.unique(y)
        self.net_ = MlpNet(F.shape[1], [int(h) for h in self.hidden], len(self.classes_))
        self.history_ = _train_torch(self.net_, F, _class_index(self.classes_, y), sample_weight, lr=float(self.lr),
                                     batch_size=int(self.batch_size), epochs=int(self.epochs), seed=int(self.seed),
                                     weight_decay=float(self.weight_decay))
        return self

    def predict_proba(self, X):
        check_is_fitted(self)
        return _torch_proba(self.net_, flatten_windows(X), len(self.classes_))

    def n_parameters(self):
        net = getattr(self, "net_", None)
        return None if net is None else int(sum(p.numel() for p in net.parameters()))


# --------------------------------------------------------------------------- LSTM classifier
class LstmClassifierBaseline(_Baseline):
    """The thesis's LSTM classifier: the pre-trained :class:`~pipeline.models.lstm.LstmForecaster`
    frozen (never refitted), a linear + softmax head on its final hidden state h_{P+1}
    (``forecaster.encode``), trained with (sample-weighted) cross-entropy and Adam.

    Since the LSTM is frozen, h_{P+1} is computed once per fit and the head trained on it, which
    is the same model as back-propagating through a frozen LSTM, only faster.

    lr, batch_size, epochs, weight_decay, seed, threads: as :class:`MlpBaseline`.
    n_parameters(): the head plus the forecaster (what inference runs);
    n_head_parameters(): the head alone (what fit trains). ``clone`` shares the forecaster.
    """

    name = "lstm_classifier"

    def __init__(self, forecaster=None, lr: float = 5e-3, batch_size: int = 256, epochs: int = 30,
                 weight_decay: float = 0.0, seed: int = 0, threads: int = 1):
        self.forecaster = forecaster
        self.lr = lr
        self.batch_size = batch_size
        self.epochs = epochs
        self.weight_decay = weight_decay
        self.seed = seed
        self.threads = threads

    def __sklearn_clone__(self):
        params = self.get_params(deep=False)
        fc = params.pop("forecaster")
        return type(self)(forecaster=fc, **{k: clone(v, safe=False) for k, v in params.items()})

    def check_params(self) -> None:
        p = self._prefix()
        _check_torch(p, self)
        if self.forecaster is None or not hasattr(self.forecaster, "encode"):
            raise ParamError(f"{p}.forecaster", "needs a fitted LstmForecaster (the pretrain stage's output)")
        if not (isinstance(self.weight_decay, (int, float)) and self.weight_decay >= 0):
            raise ParamError(f"{p}.weight_decay", f"must be a number >= 0, got {self.weight_decay!r}")

    def features(self, X) -> np.ndarray:
        return np.ascontiguousarray(self.forecaster.encode(as_windows(X)), dtype=np.float32)

    def fit(self, X, y, sample_weight=None):
        self.check_params()
        X = as_windows(X)
        y, sample_weight = _check_y(X, y, sample_weight)
        H = self.features(X)
        torch.set_num_threads(int(self.threads))
        torch.manual_seed(int(self.seed))
        self.classes_ = np.unique(y)
        self.head_ = nn.Linear(H.shape[1], len(self.classes_))
        self.history_ = _train_torch(self.head_, H, _class_index(self.classes_, y), sample_weight, lr=float(self.lr),
                                     batch_size=int(self.batch_size), epochs=int(self.epochs), seed=int(self.seed),
                                     weight_decay=float(self.weight_decay))
        return self

    def predict_proba(self, X):
        check_is_fitted(self)
        return _torch_proba(self.head_, self.features(X), len(self.classes_))

    def n_head_parameters(self):
        head = getattr(self, "head_", None)
        return None if head is None else int(sum(p.numel() for p in head.parameters()))

    def n_parameters(self):
        head = self.n_head_parameters()
        if head is None:
            return None
        try:
            return head + int(self.forecaster.n_parameters())
        except Exception:  # a forecaster without n_parameters
            return head
