"""The float network step is written once (``nirc.floatsim``); the ONNX program is checked against
it operation by operation: from random states (currents, voltages, refractory counters, last
spikes, step counter), one step of ``model_step.onnx`` must give the same currents,
voltages (up to the summation order inside matrix products), refractory counters,
spikes and delayed rows."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
from backend_helper import compiler, rich_graph

from backends.numpy.executor import float_network
from nirc.onnx_export import build_onnx, state_spec

_art = compiler(rich_graph)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_onnx_step_equals_floatsim_step_from_random_states(seed):
    art = _art("numpy")
    rng = np.random.default_rng(seed)
    net = float_network(art)
    sess = ort.InferenceSession(build_onnx(art, 1, readout=False).SerializeToString())
    ((name, width),) = net.inputs.items()
    row = (rng.random((1, width)) < 0.3).astype(np.float64)
    state = net.initial_state()
    feed = {f"input/{name}": row}
    t = int(rng.integers(0, 3))  # t = 0 checks that a connection bias is not yet delivered
    for e in state_spec(art):
        kind, _, key = e.key.partition("/")
        if kind == "i":
            a = rng.normal(0, 1, e.shape)
            state.i[key] = a
        elif kind == "v":
            a = rng.normal(0, 1, e.shape)
            state.v[key] = a
        elif kind == "refr":
            a = rng.integers(0, 3, e.shape).astype(np.int64)
            state.refr[key] = a
        elif kind == "last":
            a = (rng.random(e.shape) < 0.4).astype(np.float64)
            state.last_spikes[key] = a
        else:
            a = np.array(t, dtype=np.int64)
        feed[f"state/{e.key}"] = a
    state.t = t
    names = [o.name for o in sess.get_outputs()]
    got = dict(zip(names, sess.run(names, feed), strict=True))
    out = net.run({name: row}, state, record_state=True)
    assert any(out[f"spikes/{p.name}"].any() for p in net.populations)
    for p in net.populations:
        np.testing.assert_array_equal(got[f"spikes/{p.name}"], out[f"spikes/{p.name}"])
        # equal up to the summation order inside matrix products (last bit)
        np.testing.assert_allclose(got[f"next/i/{p.name}"], state.i[p.name], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(got[f"next/v/{p.name}"], state.v[p.name], rtol=1e-13, atol=1e-15)
        if state.refr[p.name] is not None:
            np.testing.assert_array_equal(got[f"next/refr/{p.name}"], state.refr[p.name])
    for e in state_spec(art):
        if e.key.startswith("last/"):
            np.testing.assert_array_equal(got[f"next/{e.key}"], state.last_spikes[e.key[5:]])
    if "next/t" in got:
        assert int(got["next/t"]) == state.t


def test_state_ranges_are_the_maxima_of_the_traces():
    """``state_ranges`` (the calibration's |i|, |v| ranges without [steps, n] traces) reduces
    exactly the traces ``record_state`` gives, and leaves the spikes and the state unchanged."""
    art = _art("numpy")
    rng = np.random.default_rng(7)
    ((name, width),) = float_network(art).inputs.items()
    x = (rng.random((40, width)) < 0.3).astype(np.float64)
    a, b = float_network(art), float_network(art)
    sa, sb = a.initial_state(), b.initial_state()
    traces = a.run({name: x}, sa, record_state=True)
    ranges = b.run({name: x}, sb, state_ranges=True)
    for p in a.populations:
        np.testing.assert_array_equal(ranges[f"spikes/{p.name}"], traces[f"spikes/{p.name}"])
        for q in ("i", "v"):
            want = np.abs(traces[f"{q}/{p.name}"]).max(0)
            np.testing.assert_array_equal(ranges[f"max_abs_{q}/{p.name}"], want)
        assert np.abs(traces[f"v/{p.name}"]).max() > 0
        np.testing.assert_array_equal(sa.v[p.name], sb.v[p.name])
