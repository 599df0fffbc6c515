"""`nirc bench`: the previous release's figures are data with their date and machine; the
fixed-point kernel is a Target option the bench (and every command) can select."""

from __future__ import annotations

import numpy as np
import pytest

from nirc.commands.bench import _was, lava_status, previous_release, run_case
from nirc.targets import FIXEDPOINT_KERNELS, target_spec


def test_previous_release_is_dated_data_for_every_figure_of_issue_12():
    prev = previous_release()
    assert prev["measured"] and prev["machine"] and prev["release"]
    figs = prev["figures"]
    for key in (
        "fixedpoint_256_steps_per_s",
        "lava_256_steps_per_s",
        "numpy_10k_steps_per_s",
        "compile_10k_s",
        "sim_30k_whole_process_s",
        "closed_loop_p99_ms",
    ):
        assert key in figs and figs[key]["what"]
    assert _was(prev, "compile_10k_s", " s") == "(previous release: 558 s)"
    assert _was(prev, "fixedpoint_256_steps_per_s") == "(previous release: 10600–13700)"
    assert _was(prev, "no such figure") == ""


def test_lava_status_says_why_when_absent():
    import importlib.util

    status = lava_status()
    if importlib.util.find_spec("lava") is None:
        assert "not installed" in status
    else:
        assert status is None


def test_kernel_is_a_fixedpoint_target_option_and_both_kernels_agree():
    assert "kernel" in target_spec("fixedpoint").options and FIXEDPOINT_KERNELS[0] == "numba"
    spikes = []
    for k in FIXEDPOINT_KERNELS:
        r = run_case("fixedpoint", 64, 60, options={"kernel": k}, timeout=300)
        assert "error" not in r, r.get("trace")
        assert r["options"] == {"kernel": k} and r["steps_per_s"] > 0
        spikes.append(r["spikes"])
    assert spikes[0] == spikes[1]


def test_unknown_kernel_is_a_clear_error():
    from backends.fixedpoint import load
    from nirc.commands.bench import synthetic_liquid_graph
    from nirc.compiler import compile_graph
    from nirc.errors import NircError

    art = compile_graph(synthetic_liquid_graph(32), "fixedpoint")
    with pytest.raises(NircError, match="kernel must be one of numba, numpy"):
        load(art, kernel="cuda")
    assert np.isfinite(
        load(art, kernel="numpy").run_raster(np.zeros((3, 42), np.uint8))["spikes/liquid"].sum()
    )


@pytest.mark.slow
def test_closed_loop_bench_reports_wall_and_cpu_figures_with_the_load():
    from nirc.commands.bench import closed_loop_bench

    out = closed_loop_bench(quick=True, plants=("icub",))
    rows = [r for r in out["runs"] if "skipped" not in r]
    assert any(r["target"] == "fixedpoint" for r in rows)
    for r in rows:
        assert r["stable"] and r["load_average_1min"] >= 0
        for k in ("latency_p50_s", "latency_p99_s", "cpu_latency_p50_s", "cpu_latency_p99_s"):
            assert 0 < r[k] < 1.0
        assert r["latency_p50_s"] <= r["latency_p99_s"] and r["cpu_latency_p50_s"] <= r["cpu_latency_p99_s"]
        assert r["realtime_factor"] > 0 and r["cpu_realtime_factor"] > 0
