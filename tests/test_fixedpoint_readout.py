"""The int8 host readout of the fixed-point target."""

from __future__ import annotations

import numpy as np
import pytest

from backends.fixedpoint.readout import (
    QuantReadout,
    quantize_input,
    quantize_readout,
    readout_macs,
    run_readout,
    run_readout_int,
)
from nirc.errors import NircError
from nirc.readout import mlp_forward, mlp_macs


def random_mlp(rng, sizes):
    pairs = zip(sizes[:-1], sizes[1:], strict=True)
    return [(rng.normal(0, 1 / np.sqrt(i), (o, i)), rng.normal(0, 0.1, o)) for i, o in pairs]


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


@pytest.mark.parametrize("sizes", [(519, 64, 7), (40, 32, 32, 7), (20, 7)])
@pytest.mark.parametrize("seed", range(3))
def test_int8_readout_within_a_few_percent(sizes, seed):
    rng = np.random.default_rng(seed)
    layers = random_mlp(rng, sizes)
    calib = rng.normal(0, 1, (2000, sizes[0]))
    qr = quantize_readout(layers, calib)
    x = rng.normal(0, 1, (500, sizes[0]))  # fresh data, same distribution
    y, y_float = run_readout(qr, x), mlp_forward(layers, x)
    assert rel_rms(y, y_float) < 0.03
    assert qr.report["calibration_rel_rms_error"] < 0.03
    # the kept program is the candidate closest to the float MLP on the ordinary calibration inputs
    errors = qr.report["percentile_errors"]
    assert errors[str(qr.report["activation_percentile"])] == min(errors.values())
    # one vector at a time gives the same as a batch
    np.testing.assert_array_equal(run_readout(qr, x[3]), y[3])


def test_integer_program_ranges_and_macs():
    rng = np.random.default_rng(0)
    layers = random_mlp(rng, (50, 16, 4))
    qr = quantize_readout(layers, rng.normal(0, 1, (300, 50)))
    for w in qr.weight:
        assert w.min() >= -127 and w.max() <= 127
    x_q = quantize_input(qr, rng.normal(0, 1, (10, 50)))
    assert x_q.min() >= -127 and x_q.max() <= 127
    acc = run_readout_int(qr, x_q)
    assert acc.dtype == np.int64 and np.abs(acc).max() < 2**31
    assert readout_macs(qr) == qr.macs == mlp_macs(layers) == 50 * 16 + 16 * 4
    # hidden activations are unsigned int8: requantized ReLU outputs lie in [0, 127]
    h = np.maximum((x_q @ qr.weight[0].T) + qr.bias[0], 0)
    h = np.clip((h * qr.mult[0] + (1 << (qr.shift[0] - 1))) >> qr.shift[0], 0, 127)
    assert h.min() >= 0 and h.max() <= 127 and h.max() > 64  # the scale uses the range


def test_round_trip_through_plain_arrays():
    rng = np.random.default_rng(1)
    layers = random_mlp(rng, (30, 12, 3))
    qr = quantize_readout(layers, rng.normal(0, 1, (200, 30)))
    arrays, meta = qr.to_arrays()
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    assert arrays["0/weight"].dtype == np.int8 and arrays["0/bias"].dtype == np.int32
    assert arrays["0/mult"].dtype == np.int32 and "1/mult" not in arrays
    assert meta["layers"] == 2 and meta["macs"] == 30 * 12 + 12 * 3
    back = QuantReadout.from_arrays(arrays, meta)
    x = rng.normal(0, 1, (20, 30))
    np.testing.assert_array_equal(run_readout(back, x), run_readout(qr, x))
    hp = qr.host_program()
    assert set(hp) == {"arrays", "meta"}


def test_out_of_range_inputs_saturate_and_errors():
    rng = np.random.default_rng(2)
    layers = random_mlp(rng, (8, 4, 2))
    qr = quantize_readout(layers, rng.normal(0, 1, (100, 8)))
    assert np.all(np.isfinite(run_readout(qr, np.full(8, 1e6))))
    with pytest.raises(NircError, match=r"calibration inputs have shape \(5, 7\), expected \[N ≥ 1, 8\]"):
        quantize_readout(layers, np.zeros((5, 7)))
    with pytest.raises(NircError, match="no layers"):
        quantize_readout([], np.zeros((5, 7)))
    arrays, meta = qr.to_arrays()
    del arrays["1/bias"]
    with pytest.raises(NircError, match="array '1/bias' missing"):
        QuantReadout.from_arrays(arrays, meta)


def test_cached_float_weights_follow_the_weights():
    rng = np.random.default_rng(3)
    layers = [(rng.normal(size=(8, 5)), rng.normal(size=8)), (rng.normal(size=(2, 8)), rng.normal(size=2))]
    qr = quantize_readout(layers, rng.normal(size=(50, 5)))
    x = quantize_input(qr, rng.normal(size=(4, 5)))
    first = run_readout_int(qr, x)
    assert qr.weight_t_float() is qr.weight_t_float()  # built once
    qr.weight[0] = -qr.weight[0]  # a replaced layer is picked up, not served stale
    acc = np.maximum(x @ qr.weight[0].T + qr.bias[0], 0)
    h = np.clip((acc * qr.mult[0] + (1 << (qr.shift[0] - 1))) >> qr.shift[0], 0, 127)
    np.testing.assert_array_equal(run_readout_int(qr, x), h @ qr.weight[1].T + qr.bias[1])
    assert not np.array_equal(run_readout_int(qr, x), first)


def test_one_transient_does_not_set_the_activation_scales():
    """A rare sample (here 1 in 20,000) with features hundreds of σ out: with the largest value as
    the scale every ordinary input would round to 0. The percentile scale saturates it instead
    and keeps ordinary inputs accurate. (The calibration run's start-up transient, a whole run of
    such samples, is left out before this: ``READOUT_WARMUP_SAMPLES``.)"""
    rng = np.random.default_rng(4)
    layers = random_mlp(rng, (300, 64, 7))
    calib = rng.normal(0, 1, (20000, 300))
    calib[0, :10] = 1500.0  # the rare sample
    x = rng.normal(0, 1, (500, 300))
    y_float = mlp_forward(layers, x)
    robust = quantize_readout(layers, calib)
    assert rel_rms(run_readout(robust, x), y_float) < 0.03
    assert robust.report["activation_percentile"] < 100
    largest = quantize_readout(layers, calib, percentile=100.0)
    assert rel_rms(run_readout(largest, x), y_float) > 0.3
    with pytest.raises(NircError, match="percentile"):
        quantize_readout(layers, calib, percentile=0.0)


@pytest.mark.parametrize("sizes", [(1234, 256, 256, 7), (40, 32, 32, 7), (20, 7), (3, 5, 2)])
@pytest.mark.parametrize("seed", range(2))
def test_compiled_readout_is_the_reference_bit_for_bit(sizes, seed):
    from backends.fixedpoint.readout_kernel import COMPILED_MAX_ROWS, CompiledReadout

    rng = np.random.default_rng(seed)
    layers = random_mlp(rng, sizes)
    qr = quantize_readout(layers, rng.normal(0, 1, (300, sizes[0])))
    compiled = CompiledReadout(qr)
    assert compiled.usable
    # ordinary inputs, saturating ones (|z| far beyond the scale: ±127), exact halves of the
    # input scale (rint's ties to even), zeros
    x = rng.normal(0, 1, (COMPILED_MAX_ROWS, sizes[0]))
    x[1] *= 1e4
    x[2] = (rng.integers(-300, 300, sizes[0]) + 0.5) * qr.act_scale[0]
    x[3] = 0.0
    np.testing.assert_array_equal(compiled(x), run_readout(qr, x))
    for row in x[:4]:
        y = compiled(row)
        assert y.shape == (sizes[-1],)
        np.testing.assert_array_equal(y, run_readout(qr, row))
    # the hidden activations leave the whole int8 range used: the requantization path is exercised
    assert np.ptp(run_readout_int(qr, quantize_input(qr, x))) > 0


def test_compiled_readout_hands_non_finite_and_large_batches_to_the_reference():
    from backends.fixedpoint.readout_kernel import COMPILED_MAX_ROWS, CompiledReadout

    rng = np.random.default_rng(3)
    layers = random_mlp(rng, (30, 16, 4))
    qr = quantize_readout(layers, rng.normal(0, 1, (200, 30)))
    compiled = CompiledReadout(qr)
    x = rng.normal(0, 1, (COMPILED_MAX_ROWS + 5, 30))
    x[4, 3] = np.inf
    np.testing.assert_array_equal(compiled(x), run_readout(qr, x))
    np.testing.assert_array_equal(compiled(x[:6]), run_readout(qr, x[:6]))
    with np.errstate(invalid="ignore"):
        x[5, 0] = np.nan
        np.testing.assert_array_equal(compiled(x[5]), run_readout(qr, x[5]))


@pytest.mark.parametrize("prev_torque", ["none", "applied"])
@pytest.mark.parametrize("features", ["liquid", "both"])
def test_compiled_readout_with_the_normalisation_is_the_reference(prev_torque, features):
    """ReadoutSpec.raw_inputs and input_affine are ReadoutSpec.inputs, value for value, and the
    compiled readout with that normalisation in front is run_readout of inputs, bit for bit:
    spike counts (mostly 0, skipped against the reference input) and torques."""
    from backends.fixedpoint.readout_kernel import CompiledReadout
    from nirc.readout import ReadoutSpec

    rng = np.random.default_rng(4)
    n_liq, n_inp, dof = 50, 12, 3
    n_feat = n_liq + (n_inp if features == "both" else 0)
    n_in = n_feat + (dof if prev_torque != "none" else 0)
    layers = random_mlp(rng, (n_in, 24, 16, dof))
    spec = ReadoutSpec(
        layers,
        rng.uniform(0, 2, n_feat),
        rng.uniform(0.5, 2, n_feat),
        rng.normal(0, 1, dof),
        rng.uniform(0.5, 2, dof),
        prev_torque,
        False,
        features=features,
    )
    counts = rng.integers(0, 9, (COMPILED_ROWS, n_liq)) * (rng.random((COMPILED_ROWS, n_liq)) < 0.3)
    inp = rng.integers(0, 9, (COMPILED_ROWS, n_inp)).astype(float)
    prev = rng.normal(0, 2, (COMPILED_ROWS, dof))
    z0 = spec.inputs(counts, prev, inp)
    offset, scale = spec.input_affine()
    raw = spec.raw_inputs(counts, prev, inp)
    np.testing.assert_array_equal((raw - offset) / scale, z0)
    qr = quantize_readout(layers, z0)
    compiled = CompiledReadout(qr, offset, scale)
    np.testing.assert_array_equal(compiled(raw), run_readout(qr, z0))
    np.testing.assert_array_equal(compiled(raw[2]), run_readout(qr, z0[2]))
    np.testing.assert_array_equal(compiled.reference(raw), run_readout(qr, z0))


COMPILED_ROWS = 8
