"""The int8 host readout (:mod:`nirc.readout_int8`) compiled, for the closed loop's single samples.

:func:`nirc.readout_int8.run_readout` is the reference: float64 BLAS products of the integer
values, exact because every partial sum is an integer below 2^53. For one sample that product is
memory-bound (the first layer of a 1024-neuron liquid's readout, 1234×256 weights, is 2.5 MB as
float64) and, on OpenBLAS, multi-threaded, so it costs ~0.1–0.3 ms and jitters under load. Here
the same integer program runs in one compiled call on the int8 weights:

* the readout's normalisation ``z = (raw − offset)/scale`` (:meth:`nirc.readout.ReadoutSpec.
  input_affine`) and the input quantization ``clip(rint(z / s_0), ±127)``, with the reference's
  IEEE operations in its order (no fast-math), so the same int8 values;
* each layer as ``acc = b + W·x₀ + Σ_{j: x_j ≠ x₀_j} W[:, j]·(x_j − x₀_j)``, an integer identity:
  ``x₀`` is the quantized input of an all-zero raw vector (spike counts are mostly 0, so most of
  the first layer's columns are skipped) and 0 for the hidden layers (ReLU outputs are often 0);
  ``b + W·x₀`` is computed once, in int64. The column sums are int32, exact: every partial sum is
  bounded by 127·254·inputs < 2^31 (checked when the program is built);
* the int64 bias, ReLU and requantization of the reference, and the last layer's int64
  accumulators, scaled to floats as ``run_readout`` scales them.

So the outputs are bit-identical (``tests/test_fixedpoint_readout.py`` checks it on random
programs and inputs). Inputs with a non-finite value go to the reference (whose casts of NaN
define the result), as do batches of more than :data:`COMPILED_MAX_ROWS` rows, where a matrix
product beats the column loop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nirc.readout_int8 import INT8_MAX, QuantReadout, quantize_input, run_readout

COMPILED_MAX_ROWS = 16  # larger batches (teacher-forced datasets) take the BLAS reference
_INT32_LIMIT = 2**31


@njit(cache=True, nogil=True)
def _quantize(raw, offset, scale, scale0, x):
    """``x = clip(rint(((raw − offset)/scale) / s_0), ±127)`` as int16; False if not finite."""
    for j in range(raw.shape[0]):
        q = ((raw[j] - offset[j]) / scale[j]) / scale0
        if not np.isfinite(q):
            return False
        q = np.rint(q)
        q = INT8_MAX if q > INT8_MAX else (-INT8_MAX if q < -INT8_MAX else q)
        x[j] = np.int16(q)
    return True


@njit(cache=True, nogil=True)
def _columns(w_t, x, x0, dot):
    """``dot[o] = Σ_{j: x_j ≠ x0_j} w_t[j, o]·(x_j − x0_j)`` in int32 (``w_t`` int8 [in, out])."""
    n_out = w_t.shape[1]
    for o in range(n_out):
        dot[o] = 0
    for j in range(w_t.shape[0]):
        d = np.int32(x[j]) - np.int32(x0[j])
        if d != 0:
            for o in range(n_out):
                dot[o] += np.int32(w_t[j, o]) * d


@njit(cache=True, nogil=True)
def _readout_rows(raw, offset, scale, scale0, w_flat, shape, base, m_all, k_all, x0, x_a, x_b, dot, out):
    """Rows of ``raw`` [R, in] → int64 last-layer accumulators ``out`` [R, outputs]; False (and
    ``out`` undefined) when a row holds a non-finite value.

    ``w_flat`` int8: every layer's weights transposed ([in, out], row-major), one after another;
    ``shape`` [L, 2] (outputs, inputs) per layer; ``base`` int64 ``b + W·x₀`` of every layer,
    ``m_all``, ``k_all`` the multipliers and shifts (the last layer's unused), concatenated;
    ``x0`` int16 [in] the first layer's reference input. ``x_a``, ``x_b`` int16 and ``dot`` int32
    [widest] are scratch: a layer's input, the next layer's, the column sums."""
    layers = shape.shape[0]
    zero = np.zeros(x_a.shape[0], np.int16)
    for r in range(raw.shape[0]):
        x_cur, x_next = x_a, x_b
        if not _quantize(raw[r], offset, scale, scale0, x_cur):
            return False
        w_off = 0
        o_off = 0
        for lay in range(layers):
            n_out, width = shape[lay, 0], shape[lay, 1]
            w_t = w_flat[w_off : w_off + n_out * width].reshape((width, n_out))
            _columns(w_t, x_cur, x0 if lay == 0 else zero, dot)
            if lay == layers - 1:
                for o in range(n_out):
                    out[r, o] = base[o_off + o] + dot[o]
            else:
                for o in range(n_out):
                    acc = base[o_off + o] + dot[o]
                    acc = acc if acc > 0 else np.int64(0)  # ReLU (scales are positive)
                    k = k_all[o_off + o]
                    y = (acc * m_all[o_off + o] + (np.int64(1) << (k - 1))) >> k
                    x_next[o] = np.int16(INT8_MAX if y > INT8_MAX else y)
                x_cur, x_next = x_next, x_cur
            w_off += n_out * width
            o_off += n_out
    return True


class CompiledReadout:
    """The int8 program of a :class:`~nirc.readout_int8.QuantReadout` as one compiled call, with
    the readout's input normalisation ``(raw − offset)/scale`` in front (none by default).
    ``__call__(raw)`` is ``run_readout(qr, (raw − offset)/scale)``, bit for bit."""

    def __init__(self, qr: QuantReadout, offset: np.ndarray | None = None, scale: np.ndarray | None = None):
        self.qr = qr
        widths = [int(w.shape[1]) for w in qr.weight]
        self.n_in, self.n_out = widths[0], int(qr.weight[-1].shape[0])
        self.offset = np.zeros(self.n_in) if offset is None else np.ascontiguousarray(offset, np.float64)
        self.scale = np.ones(self.n_in) if scale is None else np.ascontiguousarray(scale, np.float64)
        if self.offset.shape != (self.n_in,) or self.scale.shape != (self.n_in,):
            raise ValueError(f"normalisation vectors must have shape ({self.n_in},)")
        self.usable = all(
            int(np.abs(w).max(initial=0)) <= INT8_MAX and INT8_MAX * 2 * INT8_MAX * n < _INT32_LIMIT
            for w, n in zip(qr.weight, widths, strict=True)
        )
        dtype = np.int8 if self.usable else np.int64  # (unused when not usable)
        self._w_flat = np.concatenate([np.ascontiguousarray(w.T, dtype=dtype).reshape(-1) for w in qr.weight])
        self._shape = np.array([w.shape for w in qr.weight], np.int64).reshape(-1, 2)
        # the first layer's reference input: the quantized normalisation of an all-zero raw vector
        z0 = (np.zeros(self.n_in) - self.offset) / self.scale
        with np.errstate(invalid="ignore"):
            self._x0 = quantize_input(qr, z0).astype(np.int16)
        self.usable = self.usable and bool(np.all(np.isfinite(z0)))
        w0 = np.asarray(qr.weight[0], np.int64)
        base = [np.asarray(qr.bias[0], np.int64) + w0 @ self._x0.astype(np.int64)]
        base += [np.asarray(b, np.int64) for b in qr.bias[1:]]
        self._base = np.concatenate(base)
        pad = [np.zeros(len(qr.bias[-1]), np.int64)]
        self._mult = np.concatenate([np.asarray(m, np.int64) for m in qr.mult] + pad)
        self._shift = np.concatenate([np.asarray(k, np.int64) for k in qr.shift] + pad)
        self._scale0 = float(qr.act_scale[0])
        self._out_scale = qr.weight_scale[-1] * qr.act_scale[-1]
        widest = max(widths + [int(w.shape[0]) for w in qr.weight])
        self._x_a, self._x_b = np.zeros(widest, np.int16), np.zeros(widest, np.int16)
        self._dot = np.zeros(widest, np.int32)

    def warm_up(self) -> None:
        """Load the compiled code (a readout of the offset; the program has no state)."""
        self(self.offset[None])

    def reference(self, raw: np.ndarray) -> np.ndarray:
        """What :meth:`__call__` computes, by the reference: ``run_readout`` of the normalised input."""
        return run_readout(self.qr, (np.asarray(raw, np.float64) - self.offset) / self.scale)

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        """Raw inputs [in] or [N, in] → float outputs [out] or [N, out]."""
        r2 = np.asarray(raw, dtype=np.float64)
        one = r2.ndim == 1
        if one:
            r2 = r2[None]
        if not self.usable or r2.ndim != 2 or r2.shape[1] != self.n_in or len(r2) > COMPILED_MAX_ROWS:
            return self.reference(raw)
        acc = np.empty((len(r2), self.n_out), np.int64)
        ok = _readout_rows(
            np.ascontiguousarray(r2),
            self.offset,
            self.scale,
            self._scale0,
            self._w_flat,
            self._shape,
            self._base,
            self._mult,
            self._shift,
            self._x0,
            self._x_a,
            self._x_b,
            self._dot,
            acc,
        )
        if not ok:
            return self.reference(raw)
        y = acc * self._out_scale
        return y[0] if one else y
