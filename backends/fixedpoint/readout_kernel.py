"""The int8 host readout (:mod:`nirc.readout_int8`) compiled, for the closed loop's single samples.

:func:`nirc.readout_int8.run_readout` is the reference: float64 BLAS products of the integer
values, exact because every partial sum is an integer below 2^53. For one sample that product is
memory-bound (the first layer of a 1024-neuron liquid's readout, 1234×256 weights, is 2.5 MB as
float64) and, on OpenBLAS, multi-threaded, so it costs ~0.1–0.3 ms and jitters under load. Here
the same integer program runs in one compiled call on the int8 weights (0.3 MB):
quantization of the input, each layer's product with an int32 accumulator (exact: every partial
sum is bounded by 127·127·inputs, checked to be below 2^31 when the program is built), the int64
bias, ReLU and requantization of the reference, and the last layer's int64 accumulators. The
float operations (``rint(z / s_0)``, the final scaling) are the reference's own IEEE operations,
so the outputs are bit-identical (``tests/test_fixedpoint_readout.py`` checks it on random
programs and inputs).

Inputs with a non-finite value are handed to the reference (whose casts of NaN define the
result), as are batches of more than :data:`COMPILED_MAX_ROWS` rows, where a matrix product beats
row-by-row dot products.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nirc.readout_int8 import INT8_MAX, QuantReadout, run_readout

COMPILED_MAX_ROWS = 16  # larger batches (teacher-forced datasets) take the BLAS reference
_INT32_LIMIT = 2**31


@njit(cache=True, nogil=True)
def _dense(w, x, out):
    """``out[o] = Σ_j w[o, j]·x[j]`` for int8 ``w`` [outputs, inputs] and int16 ``x``, in int32: exact,
    |partial sums| ≤ 127·127·inputs < 2^31 (a loop of its own, so that it vectorises)."""
    for o in range(w.shape[0]):
        s = np.int32(0)
        for j in range(w.shape[1]):
            s += np.int32(w[o, j]) * np.int32(x[j])
        out[o] = s


@njit(cache=True, nogil=True)
def _readout_rows(z, scale0, w1, w_hidden, b_all, m_all, k_all, shape, x_a, x_b, dot, out):
    """Rows of ``z`` [R, in] → int64 last-layer accumulators ``out`` [R, outputs]; False (and
    ``out`` undefined) when a row holds a non-finite value.

    ``w1`` int8 [h_1, in] (the first layer); ``w_hidden`` int8 the later layers' weights
    flattened row-major one after another; ``shape`` [L, 2] (outputs, inputs) per layer; ``b_all``,
    ``m_all``, ``k_all`` int64 the biases, multipliers and shifts of all layers, concatenated
    (the last layer's multipliers and shifts are unused). ``x_a``, ``x_b`` int16 and ``dot``
    int32 [widest layer or input] are scratch: a layer's input and output, its products."""
    layers = shape.shape[0]
    n_in = z.shape[1]
    for r in range(z.shape[0]):
        x_cur, x_next = x_a, x_b
        for j in range(n_in):  # quantize_input: clip(rint(z / s_0), ±127)
            q = z[r, j] / scale0
            if not np.isfinite(q):
                return False
            q = np.rint(q)
            q = INT8_MAX if q > INT8_MAX else (-INT8_MAX if q < -INT8_MAX else q)
            x_cur[j] = np.int16(q)
        w_off = 0
        o_off = 0
        for lay in range(layers):
            n_out, width = shape[lay, 0], shape[lay, 1]
            if lay == 0:
                _dense(w1, x_cur, dot)
            else:
                w = w_hidden[w_off : w_off + n_out * width].reshape((n_out, width))
                _dense(w, x_cur, dot)
                w_off += n_out * width
            if lay == layers - 1:
                for o in range(n_out):
                    out[r, o] = np.int64(dot[o]) + b_all[o_off + o]
            else:
                for o in range(n_out):
                    acc = np.int64(dot[o]) + b_all[o_off + o]
                    acc = acc if acc > 0 else np.int64(0)  # ReLU (scales are positive)
                    k = k_all[o_off + o]
                    y = (acc * m_all[o_off + o] + (np.int64(1) << (k - 1))) >> k
                    x_next[o] = np.int16(INT8_MAX if y > INT8_MAX else y)
                x_cur, x_next = x_next, x_cur
            o_off += n_out
    return True


class CompiledReadout:
    """The int8 program of a :class:`~nirc.readout_int8.QuantReadout` as one compiled call;
    ``__call__`` is :func:`~nirc.readout_int8.run_readout`, bit for bit."""

    def __init__(self, qr: QuantReadout):
        self.qr = qr
        widths = [int(w.shape[1]) for w in qr.weight]
        self.usable = all(
            int(np.abs(w).max(initial=0)) <= INT8_MAX and INT8_MAX * INT8_MAX * n < _INT32_LIMIT
            for w, n in zip(qr.weight, widths, strict=True)
        )
        # int8 weights: half the bytes of int16 to stream per call (the products are int32)
        dtype = np.int8 if self.usable else np.int16
        self._w1 = np.ascontiguousarray(qr.weight[0], dtype=dtype)
        later = [np.ascontiguousarray(w, dtype=dtype).reshape(-1) for w in qr.weight[1:]]
        self._w_hidden = np.concatenate(later) if later else np.zeros(0, dtype)
        self._shape = np.array([w.shape for w in qr.weight], np.int64).reshape(-1, 2)
        self._bias = np.concatenate([np.asarray(b, np.int64) for b in qr.bias])
        pad = [np.zeros(len(qr.bias[-1]), np.int64)]
        self._mult = np.concatenate([np.asarray(m, np.int64) for m in qr.mult] + pad)
        self._shift = np.concatenate([np.asarray(k, np.int64) for k in qr.shift] + pad)
        self._scale0 = float(qr.act_scale[0])
        self._out_scale = qr.weight_scale[-1] * qr.act_scale[-1]
        widest = max(widths + [int(w.shape[0]) for w in qr.weight])
        self._x_a, self._x_b = np.zeros(widest, np.int16), np.zeros(widest, np.int16)
        self._dot = np.zeros(widest, np.int32)
        self.n_in, self.n_out = widths[0], int(qr.weight[-1].shape[0])

    def warm_up(self) -> None:
        """Load the compiled code (a readout of zeros; the program has no state)."""
        self(np.zeros((1, self.n_in)))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Float inputs [in] or [N, in] → float outputs [out] or [N, out] (``run_readout``)."""
        z2 = np.asarray(z, dtype=np.float64)
        one = z2.ndim == 1
        if one:
            z2 = z2[None]
        if not self.usable or z2.ndim != 2 or z2.shape[1] != self.n_in or len(z2) > COMPILED_MAX_ROWS:
            return run_readout(self.qr, z)
        acc = np.empty((len(z2), self.n_out), np.int64)
        ok = _readout_rows(
            np.ascontiguousarray(z2),
            self._scale0,
            self._w1,
            self._w_hidden,
            self._bias,
            self._mult,
            self._shift,
            self._shape,
            self._x_a,
            self._x_b,
            self._dot,
            acc,
        )
        if not ok:
            return run_readout(self.qr, z)
        y = acc * self._out_scale
        return y[0] if one else y
