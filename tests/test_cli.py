"""The command line: help, the compile/inspect/sim/eval/export flow, and bad input (exit 2, one line)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from nirc.cli import main


def run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_help_is_fast_and_lists_commands():
    r = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "nirc.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0
    for cmd in ("data", "train", "eval", "compile", "export", "inspect", "sim", "run", "bench", "reproduce"):
        assert cmd in r.stdout
    heavy = [
        m for m in ("torch", "mujoco", "pinocchio", "onnx") if f"| {m}\n" in r.stderr or f" {m}\n" in r.stderr
    ]
    assert not heavy, f"--help imported {heavy}"


def test_compile_inspect_sim_eval_flow(tiny_model, icub_small, tmp_path, capsys):
    model, _ = tiny_model
    data, _ = icub_small
    art = tmp_path / "m.numpy.nirc"
    code, out, err = run(
        ["compile", model, "--target", "numpy", "-o", art, "--max-neurons-per-core", "16"], capsys
    )
    assert code == 0, err
    assert art.exists() and "3 core(s)" in out
    code, out, _ = run(["inspect", art], capsys)
    assert code == 0 and "core   2" in out and "estimated energy" in out
    code, out, _ = run(["inspect", art, "--json"], capsys)
    d = json.loads(out)
    assert d["cores"]["count"] == 3 and len(d["cores"]["map"]) == 3
    width = d["inputs"]["input"]["size"]
    x = tmp_path / "x.npy"
    np.save(x, (np.random.default_rng(0).random((120, width)) < 0.2).astype(np.uint8))
    code, out, err = run(["sim", art, "--input", x, "-o", tmp_path / "t.npz"], capsys)
    assert code == 0, err
    tr = np.load(tmp_path / "t.npz")
    assert tr["spikes"].shape == (120, 48) and tr["spikes"].dtype == bool
    code, out, err = run(["eval", art, data, "--json", tmp_path / "e.json"], capsys)
    assert code == 0, err
    e = json.loads((tmp_path / "e.json").read_text())
    assert len(e["nmse"]) == 7 and "persistence" in e["baselines"] and "nominal_rnea" in e["baselines"]
    assert "beat" in out


@pytest.mark.parametrize(
    "args, needle",
    [
        (["compile", "missing.pt", "--target", "numpy"], "missing.pt: no such file"),
        (["inspect", "missing.nirc"], "no such artifact"),
        (["eval", "missing.pt", "missing.npz"], "missing.npz"),
        (["train", "missing.npz", "-o", "m.pt"], "missing.npz"),
    ],
)
def test_missing_files_exit_2_with_one_line(args, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(args, capsys)
    assert code == 2 and needle in err and "Traceback" not in err


def test_bad_raster_and_wrong_target(tiny_model, icub_small, tmp_path, capsys):
    model, _ = tiny_model
    art = tmp_path / "m.nirc"
    assert run(["compile", model, "--target", "numpy", "-o", art], capsys)[0] == 0
    bad = tmp_path / "bad.npy"
    np.save(bad, np.full((10, 3), 2, dtype=np.uint8))
    code, _, err = run(["sim", art, "--input", bad, "-o", tmp_path / "t.npz"], capsys)
    assert code == 2 and "expected [steps, 42]" in err
    np.save(bad, np.full((10, 42), 2, dtype=np.uint8))
    code, _, err = run(["sim", art, "--input", bad, "-o", tmp_path / "t.npz"], capsys)
    assert code == 2 and "only 0 and 1" in err
    code, _, err = run(["eval", art, icub_small[0], "--target", "torch"], capsys)
    assert code == 2 and "compiled for target 'numpy', not 'torch'" in err and "Traceback" not in err
    code, _, err = run(["run", art, "--plant", "icub", "--target", "fixedpoint"], capsys)
    assert code == 2 and "compiled for target 'numpy', not 'fixedpoint'" in err


def test_dt_flag_is_refused_for_model_files(tiny_model, capsys):
    code, _, err = run(["compile", tiny_model[0], "--target", "numpy", "--dt", "0.001"], capsys)
    assert code == 2 and "--dt applies to .nir files only" in err


def test_conflicting_train_flags(icub_small, tmp_path, capsys):
    code, _, err = run(["train", icub_small[0], "-o", tmp_path / "m.pt", "--particles", "3"], capsys)
    assert code == 2 and "add --search pso" in err


def test_sim_records_what_is_asked_in_compact_dtypes(tiny_model, tmp_path, capsys):
    model, _ = tiny_model
    art = tmp_path / "m.fp.nirc"
    assert run(["compile", model, "--target", "fixedpoint", "-o", art], capsys)[0] == 0
    width = json.loads(run(["inspect", art, "--json"], capsys)[1])["inputs"]["input"]["size"]
    x = tmp_path / "x.npy"
    np.save(x, (np.random.default_rng(1).random((200, width)) < 0.2).astype(np.uint8))
    code, out, err = run(["sim", art, "--input", x, "-o", tmp_path / "s.npz"], capsys)
    assert code == 0, err
    assert "steps/s" in out
    s = np.load(tmp_path / "s.npz")
    assert set(s.files) == {"spikes"} and s["spikes"].dtype == bool and s["spikes"].shape[0] == 200
    code, out, err = run(
        ["sim", art, "--input", x, "-o", tmp_path / "uv.npz", "--record", "spikes,u,v", "--kernel", "numpy"],
        capsys,
    )
    assert code == 0, err
    uv = np.load(tmp_path / "uv.npz")
    assert set(uv.files) == {"spikes", "u", "v"} and uv["u"].dtype == np.int32 and uv["v"].dtype == np.int32
    np.testing.assert_array_equal(uv["spikes"], s["spikes"])  # the numpy reference, same spikes
    code, _, err = run(
        ["sim", art, "--input", x, "-o", tmp_path / "c.npz", "--record", "u,v", "--compress"], capsys
    )
    assert code == 0, err
    c = np.load(tmp_path / "c.npz")
    assert set(c.files) == {"u", "v"}
    np.testing.assert_array_equal(c["u"], uv["u"])
    assert (tmp_path / "c.npz").stat().st_size < (tmp_path / "uv.npz").stat().st_size


def test_sim_rejects_unknown_records_and_uv_on_float_targets(tiny_model, tmp_path, capsys):
    model, _ = tiny_model
    art = tmp_path / "m.nirc"
    assert run(["compile", model, "--target", "numpy", "-o", art], capsys)[0] == 0
    x = tmp_path / "x.npy"
    np.save(x, np.zeros((5, 42), np.uint8))
    code, _, err = run(["sim", art, "--input", x, "-o", tmp_path / "t.npz", "--record", "spikes,w"], capsys)
    assert code == 2 and "--record: w" in err
    code, _, err = run(["sim", art, "--input", x, "-o", tmp_path / "t.npz", "--record", "u"], capsys)
    assert code == 2 and "fixed-point" in err


def test_fixedpoint_sim_imports_no_scipy_sparse_nor_torch(tiny_model, tmp_path, capsys):
    model, _ = tiny_model
    art = tmp_path / "m.fp.nirc"
    assert run(["compile", model, "--target", "fixedpoint", "-o", art], capsys)[0] == 0
    x = tmp_path / "x.npy"
    np.save(x, np.zeros((5, 42), np.uint8))
    code = "import sys; from nirc.cli import main; r = main(sys.argv[1:]); "
    code += "print('LOADED', sorted(m for m in sys.modules if m in ('torch', 'scipy.sparse')))"
    r = subprocess.run(
        [sys.executable, "-c", code, "sim", str(art), "--input", str(x), "-o", str(tmp_path / "t.npz")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "LOADED []" in r.stdout
