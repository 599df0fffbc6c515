"""A teacher-forced run in pieces (bounded memory) gives the whole run's torques."""

from __future__ import annotations

import numpy as np
import pytest

import nirc.hostprog as hostprog
from backends.registry import load_executor
from nirc.compiler import compile_file


@pytest.mark.parametrize("target", ["fixedpoint", "numpy"])
def test_run_dataset_in_pieces_equals_one_piece(tiny_model, icub_small, target, monkeypatch):
    _, ds = icub_small
    art = compile_file(str(tiny_model[0]), target)
    n = 300
    episode = np.r_[np.zeros(170, np.int64), np.ones(n - 170, np.int64)]  # two episodes
    whole = load_executor(art).run_dataset(ds.x[:n], ds.prev_tau[:n], episode)
    monkeypatch.setattr(hostprog, "DATASET_CHUNK", 37)  # pieces that straddle no episode boundary
    pieces = load_executor(art).run_dataset(ds.x[:n], ds.prev_tau[:n], episode)
    if target == "fixedpoint":
        np.testing.assert_array_equal(pieces, whole)
    else:  # the same float64 steps; the readout's BLAS may group the rows differently
        np.testing.assert_allclose(pieces, whole, rtol=1e-12, atol=1e-12)
