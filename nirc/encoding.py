"""Spike encoders of DESIGN §2 (host side): normalized samples → input raster.

Every encoder has two channels per input dimension, interleaved ``[d0+, d0−, d1+, d1−, ...]``,
and emits ``T`` raster rows per control sample. Encoders are stateful only through what the
design says carries over (delta: the previous sample; rate: the seeded generator), so feeding a
sequence in one call or sample by sample gives the same raster.
"""

from __future__ import annotations

import numpy as np

from nirc.errors import NircError

ENCODINGS = ("delta", "direct", "rate")


def evenly_spread(n: np.ndarray, steps: int) -> np.ndarray:
    """0/1 raster [steps, *n.shape]: ``n`` spikes (0 ≤ n ≤ steps) at steps ``floor(j·steps/n)``, j < n."""
    t = np.arange(steps).reshape((steps,) + (1,) * n.ndim)
    # spike at t iff some j < n has floor(j*steps/n) == t  ⇔  ceil(t*n/steps) < ceil((t+1)*n/steps)
    nn = n[None].astype(np.int64)
    first_j_at_or_after = -((-t * nn) // steps)
    first_j_after = -((-(t + 1) * nn) // steps)
    return (first_j_after > first_j_at_or_after).astype(np.uint8)


def delta_counts(dx: np.ndarray, theta: np.ndarray, steps: int) -> np.ndarray:
    """Spikes per channel for changes ``dx`` [N, d]: ``n = min(floor(|Δx|/θ), T)`` on the sign's channel."""
    n = np.minimum(np.floor(np.abs(dx) / theta), steps).astype(np.int64)
    out = np.zeros(dx.shape[:-1] + (2 * dx.shape[-1],), dtype=np.int64)
    out[..., 0::2] = np.where(dx > 0, n, 0)
    out[..., 1::2] = np.where(dx < 0, n, 0)
    return out


class Encoder:
    """Stateful host encoder. ``encode(x)`` maps normalized samples [N, d] to a raster [N·T, 2d]."""

    def __init__(
        self,
        kind: str,
        dims: int,
        steps: int,
        theta: np.ndarray | float = 0.1,
        rate_gain: float = 0.5,
        seed: int = 0,
    ):
        if kind not in ENCODINGS:
            raise NircError(f"unknown encoding {kind!r}; valid: {', '.join(ENCODINGS)}")
        if steps < 1:
            raise NircError(f"steps per sample must be ≥ 1, got {steps}")
        self.kind, self.dims, self.steps = kind, int(dims), int(steps)
        self.theta = np.broadcast_to(np.asarray(theta, dtype=np.float64), (self.dims,)).copy()
        if kind == "delta" and not (np.all(np.isfinite(self.theta)) and np.all(self.theta > 0)):
            raise NircError(f"delta encoder threshold θ must be finite and > 0, got {self.theta}")
        self.rate_gain, self.seed = float(rate_gain), int(seed)
        self.reset()

    @property
    def channels(self) -> int:
        return 2 * self.dims

    def reset(self) -> None:
        self._prev: np.ndarray | None = None
        self._rng = np.random.default_rng(self.seed)

    def encode(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if x.shape[1] != self.dims:
            raise NircError(f"encoder expects {self.dims} input dimensions, got {x.shape[1]}")
        n, T = len(x), self.steps
        if self.kind == "delta":
            prev = np.vstack([x[:1] if self._prev is None else self._prev[None], x[:-1]])
            dx = x - prev
            if self._prev is None:
                dx[0] = x[0]  # paper: the first sample is sent as it is
            self._prev = x[-1].copy()
            raster = evenly_spread(delta_counts(dx, self.theta, T), T)  # [T, N, 2d]
            return raster.transpose(1, 0, 2).reshape(n * T, self.channels)
        if self.kind == "direct":
            cur = np.empty((n, self.channels))
            cur[:, 0::2], cur[:, 1::2] = np.maximum(x, 0), np.maximum(-x, 0)
            return np.repeat(cur, T, axis=0)
        p = np.clip(np.abs(x) * self.rate_gain, 0.0, 1.0)
        u = self._rng.random((n, T, self.dims))
        fire = u < p[:, None, :]
        raster = np.zeros((n, T, self.channels), dtype=np.uint8)
        raster[..., 0::2] = fire & (x[:, None, :] > 0)
        raster[..., 1::2] = fire & (x[:, None, :] < 0)
        return raster.reshape(n * T, self.channels)
