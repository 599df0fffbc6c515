"""Shared fixtures: a small simulated dataset and a tiny trained model (session-scoped, built once)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def icub_small(tmp_path_factory):
    """800 samples of the simulated iCub arm (default profile), saved as .npz; returns (path, Dataset)."""
    from nirc.dataset import save_dataset
    from runtime.collect import collect_dataset

    ds = collect_dataset("icub", samples=800, seed=1, progress=False)
    path = tmp_path_factory.mktemp("data") / "icub_small.npz"
    save_dataset(ds, path)
    return path, ds


@pytest.fixture(scope="session")
def tiny_model(icub_small, tmp_path_factory):
    """A 48-neuron LSM trained for a few epochs on ``icub_small``; returns (path, model dict)."""
    from models.liquid import LiquidConfig
    from models.lsm import TrainConfig, calibration_raster, train_lsm
    from nirc.modelfile import save_model

    _, ds = icub_small
    model = train_lsm(
        ds, TrainConfig(epochs=8, hidden=[32], liquid=LiquidConfig(neurons=48, seed=3)), progress=False
    )
    model["calibration"] = {"raster": calibration_raster(model, ds)}
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    save_model(path, model)
    return path, model


@pytest.fixture
def rng():
    return np.random.default_rng(0)
