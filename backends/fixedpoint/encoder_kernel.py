"""The host's deterministic population encoder (:mod:`nirc.encoding`) for one control sample,
compiled: the closed loop encodes one state per control step, and as numpy expressions that is
~20 operations on arrays of a few hundred values, each costing more than its arithmetic.

:meth:`nirc.hostprog.HostSide.encode` with the ``population`` encoder (``stochastic = 0``) is the
reference: normalize ``(x − x_mean)/x_std``, rates ``gain·exp(−½((x − c_j)/σ)²)`` over the
receptive fields (:func:`nirc.encoding.receptive_fields`), counts ``min(round_half_up(r·T), T)``
laid out by :func:`nirc.encoding.evenly_spread`, and the per-sample input counts. Here the
arithmetic before and after the exponential runs compiled with the reference's IEEE operations in
its order (no fast-math), and the exponential itself is numpy's, on the same contiguous values,
so the raster and the counts are bit-identical (``tests/test_fixedpoint_executor.py`` checks it).
A state with a non-finite value goes to the reference.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nirc.encoding import evenly_spread, receptive_fields
from nirc.hostprog import HostSide


@njit(cache=True, nogil=True)
def _exponents(x, x_mean, x_std, centres, sigma, out):
    """``out[i·k + j] = −0.5·((x̂_i − c_ij)/σ_i)²`` with ``x̂ = (x − x_mean)/x_std``; False when
    a value is not finite."""
    d, k = centres.shape
    for i in range(d):
        xn = (x[i] - x_mean[i]) / x_std[i]
        if not np.isfinite(xn):
            return False
        for j in range(k):
            e = (xn - centres[i, j]) / sigma[i, 0]
            out[i * k + j] = -0.5 * (e * e)
    return True


@njit(cache=True, nogil=True)
def _spikes(rates_exp, gain, steps, table, raster, counts):
    """Counts ``min(floor(gain·e·T + 0.5), T)`` per channel laid out as ``raster`` [T, channels]
    rows from ``table`` [T + 1, T]; ``counts`` [channels] the raster's column sums."""
    for m in range(rates_exp.shape[0]):
        y = np.floor((gain * rates_exp[m]) * steps + 0.5)
        n = steps if y > steps else np.int64(y)
        total = 0
        for t in range(steps):
            s = table[n, t]
            raster[t, m] = s
            total += s
        counts[m] = total


class PopulationEncoderKernel:
    """``HostSide.encode`` for one raw state [3·dof] of a deterministic population code; see the
    module docstring. :meth:`usable` says whether a host program's encoder is one."""

    def __init__(self, host: HostSide):
        if not self.usable(host):
            raise ValueError("not a deterministic population encoder")
        enc = host.encoder
        self.host = host
        self.steps = int(host.steps)
        self.centres, self.sigma = (np.ascontiguousarray(a, np.float64) for a in receptive_fields(enc.params))
        self.gain = float(enc.params["gain"])
        self.x_mean = np.ascontiguousarray(host.x_mean, np.float64).reshape(-1)
        self.x_std = np.ascontiguousarray(host.x_std, np.float64).reshape(-1)
        self.channels = self.centres.size
        self.table = np.ascontiguousarray(evenly_spread(np.arange(self.steps + 1), self.steps).T)
        self._exp = np.zeros(self.channels)

    @staticmethod
    def usable(host: HostSide) -> bool:
        enc = host.encoder
        return (
            enc.kind == "population"
            and not int(enc.params["stochastic"])
            and enc.dims == len(np.reshape(host.x_mean, -1)) == len(np.reshape(host.x_std, -1))
        )

    def warm_up(self) -> None:
        """Load the compiled code (the encoder has no state; the host's last input counts are
        left as they were)."""
        kept = self.host.last_input_counts
        self.encode_one(self.x_mean.copy())
        self.host.last_input_counts = kept

    def encode_one(self, x_raw: np.ndarray) -> np.ndarray | None:
        """The raster uint8 [T, channels] of one raw state, with ``host.last_input_counts`` set as
        ``HostSide.encode`` sets it; None (nothing set) when the state is not finite or not [3·dof]."""
        x = np.asarray(x_raw, dtype=np.float64).reshape(-1)
        if x.shape != self.x_mean.shape or not _exponents(
            x, self.x_mean, self.x_std, self.centres, self.sigma, self._exp
        ):
            return None
        e = np.exp(self._exp)
        raster = np.empty((self.steps, self.channels), np.uint8)
        counts = np.empty((1, self.channels), np.float64)
        _spikes(e, self.gain, self.steps, self.table, raster, counts[0])
        self.host.last_input_counts = counts
        return raster
