"""The compiler: IR validation, design rules, passes, artifacts (round trip, loader hardening)."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nirc.artifact import load_artifact, save_artifact
from nirc.compiler import compile_file, compile_graph
from nirc.errors import DesignRuleError, NircError
from nirc.ir import Connection, Discretization, Graph, InputNode, OutputNode, Population
from nirc.passes.chip import chip_profile
from nirc.targets import TARGETS


def small_graph(n=30, n_in=6, seed=0, **pop) -> Graph:
    rng = np.random.default_rng(seed)
    w_in = (rng.random((n, n_in)) < 0.5) * rng.uniform(0.1, 0.6, (n, n_in))
    w_rec = (rng.random((n, n)) < 0.2) * rng.normal(0, 0.3, (n, n))
    params = dict(delta_i=0.3, delta_v=0.1, v_th=1.0, bias=0.0) | pop
    return Graph(
        inputs={"input": InputNode("input", n_in)},
        populations={"liquid": Population("liquid", n, **params)},
        connections={
            "input_to_liquid": Connection("input_to_liquid", "input", "liquid", w_in),
            "liquid_to_liquid": Connection("liquid_to_liquid", "liquid", "liquid", w_rec),
        },
        outputs={"out": OutputNode("out", "liquid")},
        discretization=Discretization(dt=1e-3, steps_per_sample=10),
    )


# ------------------------------------------------------------------ IR nodes validate themselves
def test_ir_rejects_bad_nodes():
    with pytest.raises(NircError, match="non-finite"):
        Connection("c", "input", "liquid", np.array([[np.nan]]))
    with pytest.raises(NircError, match="2-D"):
        Connection("c", "input", "liquid", np.zeros(3))
    with pytest.raises(NircError, match="shape"):
        Population("p", 3, delta_i=np.ones(2), delta_v=0.1, v_th=1, bias=0)
    with pytest.raises(NircError, match="dt"):
        Discretization(dt=0.0, steps_per_sample=1)
    with pytest.raises(NircError, match="reset"):
        Discretization(dt=1e-3, steps_per_sample=1, reset="subtract")


# ------------------------------------------------------------------ design rules, one test each
def test_rule_connection_shapes():
    g = small_graph()
    g.connections["input_to_liquid"].weight = np.zeros((30, 5))
    with pytest.raises(DesignRuleError, match="input_to_liquid: weight shape"):
        compile_graph(g, "numpy")


def test_rule_decays_in_range():
    g = small_graph(delta_v=1.5)
    with pytest.raises(DesignRuleError, match="delta_v = 1.5 is outside"):
        compile_graph(g, "numpy")


def test_rule_fixedpoint_threshold_positive():
    g = small_graph(v_th=-1.0)
    with pytest.raises(DesignRuleError, match="v_th"):
        compile_graph(g, "fixedpoint")


def test_rule_fixedpoint_takes_spikes_only():
    g = small_graph()
    g.inputs["input"].kind = "current"
    with pytest.raises(DesignRuleError, match="fixed-point cores take spikes only"):
        compile_graph(g, "fixedpoint")


def test_rule_every_population_reachable():
    g = small_graph()
    g.populations["orphan"] = Population("orphan", 4, delta_i=0.5, delta_v=0.5, v_th=1.0, bias=0.0)
    with pytest.raises(DesignRuleError, match="orphan: population receives no input"):
        compile_graph(g, "numpy")


def test_all_violations_are_collected_together():
    g = small_graph(delta_v=1.5)
    g.populations["orphan"] = Population("orphan", 4, delta_i=0.5, delta_v=0.5, v_th=1.0, bias=0.0)
    with pytest.raises(DesignRuleError) as e:
        compile_graph(g, "numpy")
    assert len(e.value.violations) == 2


def _fixedpoint_ready() -> bool:
    try:
        import nirc.passes.quantize  # noqa: F401
    except ImportError:
        return False
    return True


needs_fixedpoint = pytest.mark.skipif(not _fixedpoint_ready(), reason="quantize pass not built yet")


@needs_fixedpoint
def test_rule_core_input_axons():
    with pytest.raises(DesignRuleError, match=r"input axons \(\d+\) exceed the per-core limit \(3\)"):
        compile_graph(
            small_graph(), "fixedpoint", chip=chip_profile(max_input_axons=3, max_neurons_per_core=1)
        )


@needs_fixedpoint
def test_rule_core_synaptic_memory():
    with pytest.raises(DesignRuleError, match=r"synaptic memory .* exceeds the per-core limit"):
        compile_graph(
            small_graph(), "fixedpoint", chip=chip_profile(synaptic_memory_bytes=1, max_neurons_per_core=1)
        )


@needs_fixedpoint
def test_rule_cores_per_chip_and_chips():
    # 30 neurons on cores of 8: 4 cores, on chips of 2 cores: 2 chips, more than a 1-chip system
    with pytest.raises(
        DesignRuleError, match=r"cores used \(4\) need 2 chips of 2 cores, more than the limit \(1\)"
    ):
        compile_graph(
            small_graph(), "fixedpoint", chip=chip_profile(max_neurons_per_core=8, max_cores=2, max_chips=1)
        )


@needs_fixedpoint
def test_more_cores_than_a_chip_holds_span_several_chips_with_chip_hops_counted():
    from backends.fixedpoint import load

    one = compile_graph(small_graph(), "fixedpoint", chip=chip_profile(max_neurons_per_core=8))
    many = compile_graph(small_graph(), "fixedpoint", chip=chip_profile(max_neurons_per_core=8, max_cores=2))
    assert one.manifest["cores"]["chips"] == 1 and "chip_shape" not in one.manifest["cores"]
    cores = many.manifest["cores"]
    assert cores["count"] == 4 and cores["chips"] == 2 and cores["chip_of_core"] == [0, 0, 1, 1]
    assert cores["chip_shape"] == [2, 1]  # two cores side by side per chip
    raster = (np.random.default_rng(0).random((200, 6)) < 0.3).astype(np.uint8)
    runs = {}
    for name, art in (("one", one), ("many", many)):
        for kernel in ("numba", "numpy"):
            ex = load(art, kernel=kernel)
            runs[name, kernel] = (ex.run_raster(raster)["spikes/liquid"], ex.counters.as_dict())
    np.testing.assert_array_equal(runs["one", "numba"][0], runs["many", "numba"][0])  # spikes: same
    assert runs["many", "numba"][1] == runs["many", "numpy"][1]  # the kernel counts like the reference
    assert runs["one", "numba"][1]["hops_chip"] == 0 < runs["many", "numba"][1]["hops_chip"]
    assert many.manifest["reports"]["place"]["calibration_hops_chip"] > 0


def test_chip_overrides_are_checked():
    with pytest.raises(NircError, match="unknown chip"):
        chip_profile("loihi9")
    with pytest.raises(NircError, match="must be ≥ 1"):
        chip_profile(max_neurons_per_core=0)


# ------------------------------------------------------------------ passes
def test_partition_splits_and_keeps_spikes_identical():
    from backends.numpy import load

    raster = (np.random.default_rng(5).random((300, 6)) < 0.2).astype(np.uint8)
    one = compile_graph(small_graph(), "numpy", chip=chip_profile())
    many = compile_graph(small_graph(), "numpy", chip=chip_profile(max_neurons_per_core=8))
    assert one.manifest["cores"]["count"] == 1
    assert many.manifest["cores"]["count"] >= 4
    assert all(
        k <= 8 for k in many.manifest["reports"]["partition"]["populations"]["liquid"]["neurons_per_core"]
    )
    e1, e2 = load(one), load(many)
    s1, s2 = e1.run_raster(raster)["spikes/liquid"], e2.run_raster(raster)["spikes/liquid"]
    assert np.array_equal(s1, s2) and s1.sum() > 0
    assert e1.counters.hops_ew + e1.counters.hops_ns == 0
    assert e2.counters.hops_ew + e2.counters.hops_ns > 0
    assert e1.counters.synops == e2.counters.synops


@pytest.mark.parametrize("name", list(TARGETS))
def test_each_target_record_drives_compile_and_executor(name):
    """The Target record alone decides the stored arithmetic, the extra passes and the executor."""
    from backends.registry import load_executor

    spec = TARGETS[name]
    art = compile_graph(small_graph(), name)
    stored = {"du", "vth", "bias_mant"} if spec.integer else {"delta_i", "v_th", "bias"}
    assert {f"populations/liquid/{q}" for q in stored} <= set(art.arrays)
    assert ("quantize" in art.manifest["reports"]) == spec.integer
    ex = load_executor(art)
    assert ex.target == name and type(ex).__module__.startswith(spec.executor + ".")
    raster = (np.random.default_rng(1).random((40, 6)) < 0.3).astype(np.uint8)
    assert ex.run_raster(raster)["spikes/liquid"].shape == (40, 30)


def test_passes_attach_reports_and_debug_dump(monkeypatch, capsys):
    monkeypatch.setenv("NIRC_DEBUG", "1")
    art = compile_graph(small_graph(), "numpy")
    assert {"validate", "normalize", "calibrate", "partition", "place"} <= set(art.manifest["reports"])
    assert "IR after pass partition" in capsys.readouterr().err


def test_calibration_warning_without_spikes():
    art = compile_graph(small_graph(v_th=1e6), "numpy")
    assert any("produced no spikes" in w for w in art.manifest["warnings"])


# ------------------------------------------------------------------ artifacts
def test_artifact_round_trip_field_by_field(tmp_path):
    art = compile_graph(small_graph(), "numpy")
    p = save_artifact(art, tmp_path / "a.nirc")
    back = load_artifact(p)
    assert back.manifest == json.loads(json.dumps(art.manifest))
    assert set(back.arrays) == set(art.arrays)
    for k, a in art.arrays.items():
        assert back.arrays[k].dtype == a.dtype and np.array_equal(back.arrays[k], a), k


def test_artifact_contains_no_pickle(tmp_path):
    art = compile_graph(small_graph(), "numpy")
    p = save_artifact(art, tmp_path / "a.nirc")
    with zipfile.ZipFile(p) as z:
        npy = sorted(n for n in z.namelist() if n.endswith(".npy"))
        assert npy == sorted(f"{k}.npy" for k in art.arrays)
        for n in npy:  # every member loads without pickle and is the array that was saved
            a = np.load(io.BytesIO(z.read(n)), allow_pickle=False)
            assert a.dtype != object and np.array_equal(a, art.arrays[n[: -len(".npy")]]), n


def _rewrite(src, dst, mutate):
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    mutate(members)
    with zipfile.ZipFile(dst, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    return dst


@pytest.fixture
def saved(tmp_path):
    return save_artifact(compile_graph(small_graph(), "numpy"), tmp_path / "ok.nirc")


def test_newer_version_is_refused(saved, tmp_path):
    def bump(m):
        man = json.loads(m["manifest.json"])
        man["version"] = 99
        m["manifest.json"] = json.dumps(man).encode()

    with pytest.raises(NircError, match="version 99 is newer"):
        load_artifact(_rewrite(saved, tmp_path / "v.nirc", bump))


def test_truncated_artifact_is_refused(saved, tmp_path):
    data = saved.read_bytes()
    bad = tmp_path / "t.nirc"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(NircError, match="t.nirc"):
        load_artifact(bad)


def test_nan_weight_and_wrong_shape_are_refused(saved, tmp_path):
    def nan(m):
        buf = io.BytesIO()
        w = np.load(io.BytesIO(m["connections/liquid_to_liquid/weight.npy"]))
        w[0, 0] = np.nan
        np.save(buf, w)
        m["connections/liquid_to_liquid/weight.npy"] = buf.getvalue()

    with pytest.raises(NircError, match="liquid_to_liquid: weight must be finite"):
        load_artifact(_rewrite(saved, tmp_path / "n.nirc", nan))

    def shape(m):
        buf = io.BytesIO()
        np.save(buf, np.zeros((3, 3)))
        m["connections/input_to_liquid/weight.npy"] = buf.getvalue()

    with pytest.raises(NircError, match=r"input_to_liquid: weight shape \(3, 3\)"):
        load_artifact(_rewrite(saved, tmp_path / "s.nirc", shape))


def test_pickled_member_is_refused(saved, tmp_path):
    def pick(m):
        buf = io.BytesIO()
        np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
        m["host/evil.npy"] = buf.getvalue()

    with pytest.raises(NircError, match="not a plain .npy"):
        load_artifact(_rewrite(saved, tmp_path / "p.nirc", pick))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=2000))
def test_random_bytes_never_crash_the_loader(tmp_path, data):
    p = tmp_path / "r.nirc"
    p.write_bytes(data)
    with pytest.raises(NircError):
        load_artifact(p)


@settings(max_examples=15, deadline=None)
@given(
    st.integers(2, 25), st.integers(1, 8), st.integers(0, 10_000), st.floats(0.05, 1.0), st.floats(0.0, 1.0)
)
def test_random_graphs_compile_and_reload(n, n_in, seed, di, dv):
    """Any small graph compiles, splits into exactly ⌈n/7⌉ cores of ≤ 7 neurons (no other limit
    binds at this size), survives save → load unchanged, and the reloaded artifact runs the same."""
    import tempfile

    from backends.numpy import load

    art = compile_graph(
        small_graph(n=n, n_in=n_in, seed=seed, delta_i=di, delta_v=dv),
        "numpy",
        chip=chip_profile(max_neurons_per_core=7),
    )
    assert art.manifest["cores"]["count"] == -(-n // 7)
    assert max(art.manifest["reports"]["partition"]["populations"]["liquid"]["neurons_per_core"]) <= 7
    with tempfile.TemporaryDirectory() as d:
        back = load_artifact(save_artifact(art, f"{d}/r.nirc"))
    assert back.manifest == json.loads(json.dumps(art.manifest))
    assert set(back.arrays) == set(art.arrays)
    for k, a in art.arrays.items():
        assert back.arrays[k].dtype == a.dtype and np.array_equal(back.arrays[k], a), k
    raster = (np.random.default_rng(seed).random((50, n_in)) < 0.3).astype(np.uint8)
    assert np.array_equal(
        load(art).run_raster(raster)["spikes/liquid"], load(back).run_raster(raster)["spikes/liquid"]
    )


def test_model_file_compiles_and_matches_training_features(tiny_model, icub_small):
    """The compiled numpy artifact reproduces the features the readout was trained on."""
    from backends.numpy import load
    from models.liquid import Liquid, LiquidConfig
    from models.lsm import liquid_counts, liquid_network
    from nirc.encoding import encoder_from_config
    from nirc.protocol import normalization

    path, model = tiny_model
    _, ds = icub_small
    ex = load(compile_file(str(path), "numpy"))
    counts = []
    ex.reset()
    for k in range(50):
        counts.append(ex.counts_for(ds.x[k][None])[0])
    cfg = model["config"]
    norm = normalization(ds)
    x = (ds.x[:50] - norm["x_mean"]) / norm["x_std"]
    enc = encoder_from_config(cfg, x.shape[1], model["encoder"]["theta"])
    liq = Liquid(model["state"]["liquid.w_in"], model["state"]["liquid.w_rec"], None, None)
    net = liquid_network(liq, LiquidConfig.from_dict(cfg["liquid"]), enc.channels)
    ref = liquid_counts(net, enc, x, ds.episode[:50], cfg["steps"])
    assert np.array_equal(np.array(counts), ref)


@needs_fixedpoint
def test_calibration_in_chunks_gives_the_same_artifact(monkeypatch):
    import nirc.passes.calibrate as calibrate

    whole = compile_graph(small_graph(), "fixedpoint")
    monkeypatch.setattr(calibrate, "TRACE_BYTES", 16 * 30 * 7)  # 7 steps per chunk
    chunked = compile_graph(small_graph(), "fixedpoint")
    assert whole.arrays.keys() == chunked.arrays.keys()
    for k, a in whole.arrays.items():
        np.testing.assert_array_equal(a, chunked.arrays[k], err_msg=k)
    assert whole.manifest["reports"]["calibrate"] == chunked.manifest["reports"]["calibrate"]
