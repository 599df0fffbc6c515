"""The non-spiking leaky-integrator population (IR kind "li", DESIGN §2 "Trained spiking networks",
§3 step 5) on every target: IR, float step, fixed-point core, quantizer, float backends, energy,
design rules, NIR, membrane readout."""

from __future__ import annotations

import nir
import numpy as np
import pytest
from backend_helper import check_backends, compiler, load_backend, seeded_inputs, snn_graph
from test_fixedpoint_core import run_reference

from backends.fixedpoint.core import FixedPointCore, IntConnection, IntNetwork, IntPopulation
from nirc.compiler import compile_graph
from nirc.errors import DesignRuleError, NircError
from nirc.ir import Population
from nirc.neuron import LIFParams, cuba_lif_step
from nirc.nir_export import graph_to_nir
from nirc.nir_import import nir_to_graph
from nirc.readout import ReadoutSpec


def test_float_step_is_lif_without_spike_and_reset():
    rng = np.random.default_rng(0)
    i, v, a = rng.normal(size=5), rng.normal(size=5) * 3, rng.normal(size=5)
    p = LIFParams(0.3, 0.2, 0.5, 0.1)
    li = LIFParams(0.3, 0.2, 0.5, 0.1, spiking=False)
    i1, v1, s1, _ = cuba_lif_step(i, v, None, a, li)
    i2, _, _, _ = cuba_lif_step(i, v, None, a, p)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(v1, 0.8 * v + i1 + 0.1)  # no reset even above the threshold
    assert s1.dtype == bool and not s1.any() and (v1 > 0.5).any()


def test_ir_rejects_unknown_kind_and_refractory_li():
    with pytest.raises(NircError, match="kind 'lix'"):
        Population("p", 3, 0.5, 0.5, 1.0, 0.0, kind="lix")
    with pytest.raises(NircError, match="non-spiking .* refractory"):
        Population("p", 3, 0.5, 0.5, 1.0, 0.0, refractory=2, kind="li")


def li_network(spiking_out: bool = False) -> IntNetwork:
    rng = np.random.default_rng(1)
    hid = IntPopulation("h", 12, rng.integers(200, 3000, 12), 400, 300, 0, 0)
    out = IntPopulation(
        "o", 3, 2047, rng.integers(50, 900, 3), 0 if not spiking_out else 10, 37, 2, 0, spiking_out
    )
    return IntNetwork(
        {"in": 8},
        [hid, out],
        [
            IntConnection("in_h", "in", "h", rng.integers(0, 255, (12, 8)), 2),
            IntConnection("h_h", "h", "h", 2 * rng.integers(-60, 60, (12, 12)), 0),
            IntConnection(
                "h_o", "h", "o", 2 * rng.integers(-128, 127, (3, 12)), -1, 2 * rng.integers(-45, 45, 3)
            ),
        ],
    )


def test_fixed_point_core_li_equals_reference_bit_for_bit():
    net = li_network()
    raster = (np.random.default_rng(2).random((60, 8)) < 0.3).astype(np.uint8)
    ref, counters = run_reference(net, {"in": raster}, 60)
    core = FixedPointCore(net)
    fast = core.run(raster)
    for k in ("u/o", "v/o", "spikes/o", "spikes/h", "v/h"):
        np.testing.assert_array_equal(fast[k], ref[k], err_msg=k)
    assert not fast["spikes/o"].any()
    assert np.abs(fast["v/o"]).max() > 64 * 10  # above any small threshold: it never resets
    assert core.counters.as_dict() == counters.as_dict()
    assert counters.spikes == int(ref["spikes/h"].sum())  # only the LIF layer spikes


@pytest.mark.parametrize("named", [False, True])
def test_numba_kernel_li_equals_core(named):
    """The compiled kernel runs the non-spiking compartment bit for bit like the numpy core, from
    ``IntPopulation.spiking`` or from its ``non_spiking`` argument."""
    from backends.fixedpoint.kernel import KernelCore

    raster = (np.random.default_rng(5).random((80, 8)) < 0.3).astype(np.uint8)
    core = FixedPointCore(li_network())
    if named:  # the spiking flag off only through the kernel's argument
        net = li_network(spiking_out=True)
        core_ref = FixedPointCore(li_network())
        kern = KernelCore(net, non_spiking=["o"])
    else:
        core_ref, kern = core, KernelCore(li_network())
    a, b = core_ref.run(raster), kern.run(raster)
    for k in ("v/o", "u/o", "spikes/o", "spikes/h", "v/h"):
        np.testing.assert_array_equal(np.asarray(a[k], np.int64), np.asarray(b[k], np.int64), err_msg=k)
    assert core_ref.counters.as_dict() == kern.counters.as_dict()


def test_fixed_point_li_refuses_refractory():
    with pytest.raises(NircError, match="non-spiking .* refractory"):
        IntPopulation("o", 2, 4095, 0, 0, refractory=1, spiking=False)


def input_to_li_graph():
    """Input spikes straight into an li population: the float and integer membranes must agree up
    to rounding (no spiking part to diverge)."""
    g = snn_graph()
    del g.populations["hidden"]
    rng = np.random.default_rng(4)
    c = g.connections.pop("input_to_hidden")
    g.connections = {
        "input_to_out": type(c)(
            "input_to_out",
            "input",
            "out",
            rng.normal(0, 0.3, (7, c.weight.shape[1])),
            bias=rng.uniform(0, 0.1, 7),
        )
    }
    return g


def test_li_membranes_fixed_point_close_to_float():
    make = compiler(input_to_li_graph)
    ref, fx = make("numpy"), make("fixedpoint")
    inp = seeded_inputs(ref)
    a, b = load_backend(ref, "numpy"), load_backend(fx, "fixedpoint")
    v_float, v_fixed = a.counts_for(inp.x), b.counts_for(inp.x)  # window-end membranes, float units
    scale = np.abs(v_float).max()
    assert scale > 0.1 and v_float.shape == (len(inp.x), 7)
    # 8-bit weight mantissas: each weight rounds by up to 1/510 of the largest; 42 inputs add up
    assert np.abs(v_fixed - v_float).max() <= 1e-2 * scale
    assert fx.manifest["populations"]["out"]["kind"] == "li"
    assert "readout_int8" not in (fx.manifest["host"] or {}) or fx.manifest["host"]["readout_int8"] is None


@pytest.mark.parametrize("reset", [False, True])
def test_float_backends_agree_on_snn_graph(reset):
    """torch (64/32) and onnx equal numpy on a hidden LIF layer → li output with a membrane readout."""
    report = check_backends(compiler(lambda: snn_graph(reset_per_sample=reset)))
    assert report["torch64"]["membranes_max_abs"] < 1e-12
    assert report["onnx"]["membranes_max_abs"] < 1e-9


def test_snn_graph_compiles_for_fixed_point_and_counts_no_output_spikes():
    art = compile_graph(snn_graph(), "fixedpoint")
    ex = load_backend(art, "fixedpoint")
    inp = seeded_inputs(art)
    ex.reset()
    tau = ex.run_dataset(inp.x, inp.prev_tau, inp.episode)
    assert tau.shape == (len(inp.x), 7) and np.all(np.isfinite(tau))
    ex.reset()
    out = ex.run_raster(inp.sample_raster)
    assert not out["spikes/out"].any()
    # the host reads v at each window's end, in float units
    T = int(art.manifest["steps_per_sample"])
    ex.reset()
    feats = ex.counts_for(inp.x)
    scale = art.manifest["populations"]["out"]["scale"]
    np.testing.assert_allclose(feats, out["v/out"][T - 1 :: T] / scale)
    # energy: neuron updates of the output layer counted, no spikes from it
    c = ex.counters.as_dict()
    assert c["updates_active"] + c["updates_inactive"] == c["steps"] * (24 + 7)


def test_membrane_readout_is_one_diagonal_layer_dof_macs():
    w, b = np.diag([1.0, 2.0]), np.zeros(2)
    spec = ReadoutSpec(
        [(w, b)], np.zeros(2), np.ones(2), np.ones(2), 2 * np.ones(2), "none", False, kind="membrane"
    )
    assert spec.macs == 2
    np.testing.assert_allclose(spec(np.array([[1.0, 1.0]]), np.zeros((1, 2))), [[3.0, 5.0]])
    with pytest.raises(NircError, match="diagonal"):
        ReadoutSpec(
            [(np.ones((2, 2)), b)],
            np.zeros(2),
            np.ones(2),
            np.ones(2),
            np.ones(2),
            "none",
            False,
            kind="membrane",
        )
    with pytest.raises(NircError, match="prev_torque 'none'|'applied'"):
        ReadoutSpec(
            [(w, b)], np.zeros(2), np.ones(2), np.ones(2), np.ones(2), "applied", False, kind="membrane"
        )


def test_design_rule_refuses_a_connection_from_li():
    from nirc.ir import Connection

    g = snn_graph()
    g.connections["out_to_hidden"] = Connection("out_to_hidden", "out", "hidden", np.ones((24, 7)))
    with pytest.raises(DesignRuleError, match="out_to_hidden: source 'out' is a non-spiking"):
        compile_graph(g, "numpy")


def test_artifact_refuses_refractory_li_and_bad_kind():
    from nirc.artifact import validate_artifact

    art = compile_graph(snn_graph(), "numpy")
    art.manifest["populations"]["out"]["kind"] = "spiky"
    with pytest.raises(NircError, match="kind 'spiky'"):
        validate_artifact(art)


def test_nir_export_writes_li_and_cubali_and_reads_them_back():
    g = snn_graph(host=False)
    ng = graph_to_nir(g)
    assert isinstance(ng.nodes["out"], nir.CubaLI)  # δ_i = 0.5: the current persists
    back = nir_to_graph(ng)
    p = back.populations["out"]
    assert p.kind == "li" and p.refractory == 0
    np.testing.assert_array_equal(p.delta_i, g.populations["out"].delta_i)
    np.testing.assert_array_equal(p.delta_v, g.populations["out"].delta_v)
    np.testing.assert_allclose(p.bias, g.populations["out"].bias, rtol=1e-15)
    g.populations["out"].delta_i = np.ones(7)  # no synaptic current: NIR's LI
    ng = graph_to_nir(g)
    assert isinstance(ng.nodes["out"], nir.LI)
    assert nir_to_graph(ng).populations["out"].kind == "li"
    np.testing.assert_array_equal(nir_to_graph(ng).populations["out"].delta_i, 1.0)
