"""One definition of the counted events (``nirc.energy.events``) and of ``reset_per_sample`` for
every target.

The network here is chosen so that fixed point and float produce the same spikes exactly
(δ_i = 1, δ_v = 0: no decay, so no rounding; integer weights, thresholds and biases, scale 64),
which lets the test check the claim of DESIGN §4: the counters depend only on spikes and
connectivity, so equal spikes give equal counters on fixedpoint, numpy, torch and onnx.
"""

from __future__ import annotations

import numpy as np
import pytest
from backend_helper import compiler, load_backend, rich_graph, seeded_inputs

from nirc.artifact import Artifact, connection_key, population_key
from nirc.energy import Counters
from nirc.energy.events import EventCounter, Synapses, fan_out, hops_per_spike, mesh_positions

TARGETS = [("fixedpoint", {"readout": "float"}), ("numpy", {}), ("torch", {"dtype": "float64"}), ("onnx", {})]
_float_art = compiler(rich_graph)  # refractory 2, two populations, biases on two connections


def exact_pair(reset_per_sample: bool = False) -> dict[str, Artifact]:
    """A float artifact and a fixed-point artifact of the same network whose spikes agree exactly."""
    base = _float_art("numpy")
    rng = np.random.default_rng(11)
    arrays = {k: v for k, v in base.arrays.items()}
    fixed = dict(arrays)
    for p, info in base.manifest["populations"].items():
        n = int(info["size"])
        theta = rng.integers(30, 60, n).astype(np.float64)
        bias = rng.integers(0, 2, n).astype(np.float64)
        arrays[population_key(p, "delta_i")] = np.ones(n)
        arrays[population_key(p, "delta_v")] = np.zeros(n)
        arrays[population_key(p, "v_th")] = theta
        arrays[population_key(p, "bias")] = bias
        for q in ("delta_i", "delta_v", "v_th", "bias"):
            fixed.pop(population_key(p, q))
        fixed[population_key(p, "du")] = np.full(n, 4095, dtype=np.int16)  # δ_i = (du + 1)/4096 = 1
        fixed[population_key(p, "dv")] = np.zeros(n, dtype=np.int16)
        fixed[population_key(p, "vth")] = theta.astype(np.int32)  # vth << 6 = θ·64
        fixed[population_key(p, "bias_mant")] = (64 * bias).astype(np.int16)
        fixed[population_key(p, "bias_exp")] = np.zeros(n, dtype=np.int8)
    for c in base.connections():
        w = c.weight
        inhibitory_ok = c.src != "input"
        lo = -12 if inhibitory_ok else 0
        wi = 2 * rng.integers(lo, 14, w.shape) * (w != 0)  # even: mixed-sign mantissas
        arrays[connection_key(c.name, "weight")] = wi.astype(np.float64)
        fixed[connection_key(c.name, "weight")] = wi.astype(np.int16)
        fixed[connection_key(c.name, "exp")] = np.array(0, dtype=np.int8)
        if c.bias is not None:
            b = 2 * rng.integers(0, 3, c.bias.shape) * (c.bias != 0)
            arrays[connection_key(c.name, "bias")] = b.astype(np.float64)
            fixed[connection_key(c.name, "bias")] = b.astype(np.int32)
    manifest = {**base.manifest, "host": {**base.manifest["host"], "reset_per_sample": reset_per_sample}}
    return {
        "float": Artifact(manifest, arrays, {}, "exact.numpy.nirc"),
        "fixedpoint": Artifact({**manifest, "target": "fixedpoint"}, fixed, {}, "exact.fixedpoint.nirc"),
    }


def _run(art: Artifact, pkg: str, opts: dict, inp) -> tuple[dict, np.ndarray, np.ndarray, dict]:
    ex = load_backend(art, pkg, **opts)
    spikes = {k: v for k, v in ex.run_raster(inp.raster).items() if k.startswith("spikes/")}
    ex.reset()
    counts = ex.counts_for(inp.x)
    tau = ex.run_dataset(inp.x, inp.prev_tau, inp.episode)
    return spikes, counts, tau, ex.counters.as_dict()


@pytest.mark.parametrize("reset", [False, True])
def test_equal_spikes_give_equal_counters_on_every_target(reset):
    pair = exact_pair(reset)
    inp = seeded_inputs(pair["float"], seed=5, samples=12)
    got = {}
    for pkg, opts in TARGETS:
        art = pair["fixedpoint"] if pkg == "fixedpoint" else pair["float"]
        got[pkg] = _run(art, pkg, opts, inp)
    ref_spikes, ref_counts, ref_tau, ref_counters = got["numpy"]
    assert ref_counters["spikes"] > 0 and ref_counters["synops"] > 0
    assert 0 < ref_counters["updates_active"] and ref_counters["updates_inactive"] > 0
    for pkg, (spikes, counts, tau, counters) in got.items():
        assert spikes.keys() == ref_spikes.keys()
        for k in ref_spikes:
            np.testing.assert_array_equal(spikes[k], ref_spikes[k], err_msg=f"{pkg} {k}")
        np.testing.assert_array_equal(counts, ref_counts, err_msg=pkg)
        np.testing.assert_allclose(tau, ref_tau, rtol=1e-9, atol=1e-12, err_msg=pkg)
        counters = {k: v for k, v in counters.items() if k not in ("wraps", "clips")}
        assert counters == {k: v for k, v in ref_counters.items() if k not in ("wraps", "clips")}, pkg


def test_reset_per_sample_changes_the_run_the_same_way_everywhere():
    inp = seeded_inputs(exact_pair()["float"], seed=5, samples=12)
    carry = exact_pair(False)
    reset = exact_pair(True)
    for pkg, opts in TARGETS:
        key = "fixedpoint" if pkg == "fixedpoint" else "float"
        a = load_backend(carry[key], pkg, **opts).counts_for(inp.x)
        b = load_backend(reset[key], pkg, **opts).counts_for(inp.x)
        assert not np.array_equal(a, b), pkg  # the choice matters for this network...
        # ...and a reset run is each sample alone from a zero state, the encoder carrying over
        one = load_backend(reset[key], pkg, **opts)
        h = one.host
        raster = h.encode(inp.x)
        T = h.steps
        want = []
        for k in range(len(inp.x)):
            one.reset_state()
            s = one.run_raster(raster[k * T : (k + 1) * T])[f"spikes/{h.window}"]
            want.append(s.sum(0))
        np.testing.assert_array_equal(b, np.array(want), err_msg=pkg)


def test_torch_batch_honours_reset_per_sample():
    art = exact_pair(True)["float"]
    inp = seeded_inputs(art, seed=2, samples=6)
    ex = load_backend(art, "torch", dtype="float64")
    batch = ex.counts_batch(np.stack([inp.x, inp.x[::-1]]))
    for b, xs in enumerate((inp.x, inp.x[::-1])):
        single = load_backend(art, "torch", dtype="float64").counts_for(xs)
        np.testing.assert_array_equal(batch[b], single)


def test_counting_rule_on_a_hand_network():
    """Two inputs → population of 3 with a bias channel; counts worked out by hand."""
    w = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 0.0]])  # input 0 reaches neurons 0 and 1
    ev = EventCounter({"in": 2}, {"p": 3}, [Synapses.of("in", "p", w, bias=np.array([0.0, 0.0, 0.5]))])
    c = Counters()
    x = np.array([[1, 1], [0, 0], [0, 1]])  # input 0 fires at step 0, input 1 at steps 0 and 2
    spikes = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0]], dtype=bool)
    ev.count(c, {"in": x}, {"p": spikes}, {"in": np.zeros(2), "p": np.zeros(3)}, t0=0)
    # synops: input 0 once × fan-out 2, input 1 (no synapses) 0, bias channel 1 × 3 steps
    assert c.synops == 2 + 3
    # active: step 1: neurons 0, 1 (input 0 of step 0) and 2 (bias, from step 1); step 2: 2 (bias)
    # and 0 (spiked)
    assert (c.updates_active, c.updates_inactive) == (5, 4)
    assert (c.spikes, c.input_spikes, c.steps) == (1, 3, 3)


def test_fan_out_hops_and_mesh_have_one_definition():
    w = np.array([[1, 0, 3], [0, 0, 4], [5, 0, 0], [6, 0, 0]])
    assert fan_out(w).tolist() == [3, 0, 2]
    pos = mesh_positions(4)
    assert pos.tolist() == [[0, 0], [1, 0], [0, 1], [1, 1]]
    syn = [Synapses.of("a", "b", w)]
    hops = hops_per_spike(syn, {"a": np.array([0, 0, 0]), "b": np.array([0, 1, 3, 3])}, pos)
    # source 0 reaches cores 0 (own), 3: one message to core 3 → 1 east-west, 1 north-south
    # source 2 reaches cores 0 (own), 1: 1 east-west
    assert hops["a"][0].tolist() == [1, 0, 1] and hops["a"][1].tolist() == [1, 0, 0]
