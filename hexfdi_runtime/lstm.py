"""The detector's LSTM layer in numpy float32: the batch kernel (many windows, each from a zero
state, one window per column) and the streaming kernel (one 50 Hz sample advances every window
in flight).

Both reproduce the float32 torch ``nn.LSTM`` (PyTorch layout, gate order i, f, g, o) to float32
rounding. numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or
anything of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations

import numpy as np

from .parameters import lstm_parameter_count


class Lstm:
    """One LSTM layer from the file's ``lstm_*`` arrays, prepared for the kernels.

    Gates are reordered to [i, f, o, g] and the sigmoid gates' rows halved (exact), so that one
    tanh over all gates gives sigmoid(z) = 0.5 + 0.5 tanh(z / 2) and tanh(g); the two biases
    are summed."""

    def __init__(self, weight_ih: np.ndarray, weight_hh: np.ndarray, bias_ih: np.ndarray, bias_hh: np.ndarray):
        H = weight_hh.shape[1]
        self.hidden_size = H
        self.n_inputs = weight_ih.shape[1]
        perm = np.r_[0:2 * H, 3 * H:4 * H, 2 * H:3 * H]
        scale = np.ones((4 * H, 1), np.float32)
        scale[:3 * H] = 0.5
        wih = weight_ih.astype(np.float32)[perm] * scale
        whh = weight_hh.astype(np.float32)[perm] * scale
        bias = (bias_ih.astype(np.float32) + bias_hh.astype(np.float32))[perm] * scale[:, 0]
        self.Wih = np.ascontiguousarray(wih)          # (4H, d)   input projection, samples as columns
        self.Whh = np.ascontiguousarray(whh)          # (4H, H)   recurrence, windows as columns
        self.bias = np.ascontiguousarray(bias)        # (4H,)

    @property
    def n_parameters(self) -> int:
        """4H d + 4H H + 8H (weight_ih, weight_hh, bias_ih, bias_hh), as
        :func:`~hexfdi_runtime.parameters.lstm_parameter_count` defines it."""
        return lstm_parameter_count(self.n_inputs, self.hidden_size)

    # ------------------------------------------------------------------ batch
    def project(self, X: np.ndarray) -> np.ndarray:
        """Input projection of samples X (m, d) float32, C-contiguous: W_ih X^T + b, (4H, m), one
        sample per column (the one routine for windows and sequences, so both round alike)."""
        out = np.matmul(self.Wih, X.T)
        out += self.bias[:, None]
        return out

    def recur(self, steps: list[np.ndarray]) -> np.ndarray:
        """Run the LSTM from a zero state over L steps given as their input projections, transposed:
        each (4H, n) float32, one window per column, bias included, gate rows ordered i, f, o, g and
        pre-scaled; returns h_L transposed, (H, n).

        Column-major windows keep every gate a contiguous block of rows, so the element-wise work
        runs on contiguous memory (measured 1.7x faster than windows as rows, whose three sigmoid
        gates are a strided slice)."""
        n, H = steps[0].shape[1], self.hidden_size
        H3 = 3 * H
        G = np.empty((4 * H, n), np.float32)
        tmp = np.empty((H, n), np.float32)
        c = np.empty((H, n), np.float32)
        h = np.empty((H, n), np.float32)
        for t, xp_t in enumerate(steps):
            if t == 0:
                G[...] = xp_t
            else:
                np.matmul(self.Whh, h, out=G)
                G += xp_t
            np.tanh(G, out=G)
            s = G[:H3]
            s *= 0.5
            s += 0.5
            if t == 0:
                np.multiply(G[:H], G[H3:], out=c)                  # c = i g
            else:
                np.multiply(G[H:2 * H], c, out=c)                  # c = f c + i g
                np.multiply(G[:H], G[H3:], out=tmp)
                c += tmp
            np.tanh(c, out=tmp)
            np.multiply(G[2 * H:H3], tmp, out=h)                   # h = o tanh(c)
        return h

    def final_hidden(self, Xn: np.ndarray, out: np.ndarray, piece: int = 1024) -> None:
        """h_{P+1} of normalised windows Xn (n, L, d) float32, each from a zero state, written
        transposed into ``out`` (H, n), in cache-sized pieces of windows."""
        n, L, d = Xn.shape
        for i in range(0, n, piece):
            part = Xn[i:i + piece]
            q = len(part)
            xp = self.project(np.ascontiguousarray(part.transpose(1, 0, 2)).reshape(L * q, d))
            out[:, i:i + q] = self.recur([xp[:, t * q:(t + 1) * q] for t in range(L)])


class LstmStream:
    """The streaming kernel: the LSTM over the last ``window_length`` samples, one sample at a time.

    Streaming keeps the LSTM chains in flight: the chain started j samples ago has seen j
    samples. The L = P + 1 chains live in the columns of a ring, [c; h; x; 1] (2H + d + 1, L),
    whose rows [h; x; 1] are ``_aug``: each sample zeroes the oldest column's c and h (a new
    chain from the zero state, one write), writes the normalised sample into every column's x
    rows, and advances all chains with one product, [W_hh | W_ih | b] (4H, H + d + 1) @ ``_aug``,
    whose gates are contiguous blocks of rows. The chain then in the column after the new one has
    seen L samples: its h is the window's h_{P+1} -- the numbers of running the window from a
    zero state. Every buffer is allocated once and contiguous, and nothing shifts (measured 3x
    faster than four per-gate products on shifted row-major states)."""

    def __init__(self, lstm: Lstm, window_length: int):
        H, d, L = lstm.hidden_size, lstm.n_inputs, window_length
        self.window_length = L
        self._W_aug = np.ascontiguousarray(np.hstack([lstm.Whh, lstm.Wih, lstm.bias[:, None]]))
        ring = self._ring = np.zeros((2 * H + d + 1, L), np.float32)   # [c; h; x; 1], contiguous rows
        self._c, self._h, self._hc = ring[:H], ring[H:2 * H], ring[:2 * H]
        self._aug = ring[H:]                                # [h; x; 1]: what the product reads
        self._x_rows = ring[2 * H:2 * H + d]
        self._x_rows_T = self._x_rows.T                     # (L, d): one sample broadcast to every chain
        G = self._G = np.zeros((4 * H, L), np.float32)
        self._tmp = np.empty((H, L), np.float32)
        self._g_views = (G[:3 * H], G[:H], G[H:2 * H], G[2 * H:3 * H], G[3 * H:])
        self.reset()

    def reset(self) -> None:
        """No chain in flight (every state zero)."""
        self._ring.fill(0.0)
        self._ring[-1] = 1.0

    def push(self, x: list, slot: int) -> None:
        """Advance every chain by the normalised sample x (d floats, rounded to float32 here);
        ``slot`` = the sample's index modulo the window length: its column starts a new chain."""
        h, c, G, tmp = self._h, self._c, self._G, self._tmp
        self._hc[:, slot] = 0.0                            # a new chain in the oldest column
        self._x_rows_T[...] = x                            # rounded to float32, into every chain
        np.matmul(self._W_aug, self._aug, out=G)           # all chains, all gates, input and bias
        np.tanh(G, out=G)
        g_sig, g_i, g_f, g_o, g_g = self._g_views
        np.multiply(g_sig, 0.5, out=g_sig)
        np.add(g_sig, 0.5, out=g_sig)
        np.multiply(g_f, c, out=c)                         # c = f c + i g
        np.multiply(g_i, g_g, out=tmp)
        np.add(c, tmp, out=c)
        np.tanh(c, out=tmp)
        np.multiply(g_o, tmp, out=h)                       # h = o tanh(c)

    def window_features(self, slot: int) -> list:
        """[h_{P+1} | X_T] (H + d floats) of the window ending at the last pushed sample (its
        ``slot``): the h of the chain that has seen the whole window, and that sample."""
        f = self._h[:, (slot + 1) % self.window_length].tolist()
        f.extend(self._x_rows[:, slot].tolist())
        return f
