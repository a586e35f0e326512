"""F's visual context with a fixed look-ahead (paper Sec. 3.3, "real-time"): the BiLSTM run online.

Offline, F's BiLSTM reads the whole video: φ_t = [→h_t, ←h_t], where the backward state ←h_t has seen every
frame after t. Streaming keeps the forward direction's state causally (one LSTM step per new frame) and runs
the backward direction over the ``lookahead`` frames after t only, from a zero state: φ_t is ready when
frame t + L has arrived (``L = 0``: the backward direction sees frame t alone, a fully causal estimate).
That is the situation F was trained in at the borders of its training fragments (10 frames of ψ padding on
each side), which is why the paper's look-ahead is 10 frames. At the end of a stream the last frames get
the frames there are (as offline at a take's end).

The LSTM runs in NumPy (float32, PyTorch's gate order i, f, g, o); F's MLP head gives ẑ_t. With a
look-ahead at least as long as the stream, the output equals :meth:`TrainedRegressor.predict
<egopose.models.regressor.TrainedRegressor.predict>`'s to float32 precision (tests/test_stream.py).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from egopose.rl.checkpoint import mlp_layers
from egopose.rl.rollout import mlp_forward


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)


class _Direction:
    """One direction of a PyTorch LSTM layer: gates = W_ih x + b_ih + W_hh h + b_hh."""

    def __init__(self, lstm, suffix: str):
        g = lambda n: getattr(lstm, f"{n}_l0{suffix}").detach().numpy().astype(np.float32)  # noqa: E731
        self.w_ih, self.w_hh = g("weight_ih"), np.ascontiguousarray(g("weight_hh").T)
        self.b = g("bias_ih") + g("bias_hh")
        self.hidden = self.w_hh.shape[0]

    def project(self, x: np.ndarray) -> np.ndarray:
        """W_ih x + b for standardised ψ x (F,) -> (4H,)"""
        return self.w_ih @ x + self.b

    def step(self, xp: np.ndarray, h: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One LSTM step from the projected input xp (4H,) and state (h, c) -> (h, c)."""
        gates = xp + h @ self.w_hh
        H = self.hidden
        i, f, o = _sigmoid(gates[:H]), _sigmoid(gates[H:2 * H]), _sigmoid(gates[3 * H:])
        c = f * c + i * np.tanh(gates[2 * H:3 * H])
        return o * np.tanh(c), c


class LookaheadContext:
    """F run online: :meth:`push` ψ_t of each new frame, get back F's output for the frames now complete.

    Each output is ``(k, ẑ_k (S,) float64 in state units, φ_k (C,) float32)``, in frame order, once frame
    k + ``lookahead`` has been pushed; :meth:`flush` gives the rest at the end of the stream."""

    def __init__(self, regressor, lookahead: int = 10):
        if lookahead < 0:
            raise ValueError(f"look-ahead must be ≥ 0 frames, got {lookahead}")
        if regressor.net.cfg.context != "bilstm":
            raise ValueError(f"streaming runs F's BiLSTM context; this F has a {regressor.net.cfg.context!r} context")
        lstm = regressor.net.context.lstm
        self.fw, self.bw = _Direction(lstm, ""), _Direction(lstm, "_reverse")
        self.head = mlp_layers({f"net.{k}": v.detach().numpy() for k, v in regressor.net.head.state_dict().items()})
        self.psi_mean = np.asarray(regressor.psi_scaler.mean, np.float32)
        self.psi_std = np.asarray(regressor.psi_scaler.std, np.float32)
        self.z_scaler = regressor.z_scaler
        self.lookahead = int(lookahead)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new video starts)."""
        H = self.fw.hidden
        self._h, self._c = np.zeros(H, np.float32), np.zeros(H, np.float32)
        self._buf: deque = deque()  # (frame, forward h, backward-projected input) of frames not yet output
        self.frames = 0

    def push(self, psi: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """ψ_t (F,) of the next frame -> the outputs that became ready (zero or one)."""
        x = ((np.asarray(psi, np.float32) - self.psi_mean) / self.psi_std).astype(np.float32)
        self._h, self._c = self.fw.step(self.fw.project(x), self._h, self._c)
        self._buf.append((self.frames, self._h, self.bw.project(x)))
        self.frames += 1
        return [self._emit()] if len(self._buf) > self.lookahead else []

    def flush(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """The outputs of the frames still waiting for their look-ahead (end of stream)."""
        out = []
        while self._buf:
            out.append(self._emit())
        return out

    def _emit(self) -> tuple[int, np.ndarray, np.ndarray]:
        H = self.bw.hidden
        h, c = np.zeros(H, np.float32), np.zeros(H, np.float32)
        for _, _, xp in reversed(self._buf):  # from the newest frame back to the oldest waiting one
            h, c = self.bw.step(xp, h, c)
        k, h_fw, _ = self._buf.popleft()
        phi = np.concatenate([h_fw, h]).astype(np.float32)
        z = self.z_scaler.decode(mlp_forward(self.head, phi[None].astype(np.float64))[0])
        return k, z, phi
