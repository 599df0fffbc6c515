"""The compile driver: frontend → passes → lowered artifact.

    validate → normalize → calibrate → [quantize] → partition → validate_resources → place → lower

``quantize`` runs for the fixed-point target only; ``validate_resources`` enforces the core
limits of the chip profile on fixed point (float targets are partitioned too, so every target
reports the same core map and hop counts).
"""

from __future__ import annotations

import os

import numpy as np

from nirc.artifact import TARGETS, Artifact
from nirc.errors import NircError
from nirc.ir import Graph
from nirc.passes.base import CompileContext, run_passes
from nirc.passes.calibrate import Calibrate
from nirc.passes.chip import ChipProfile, chip_profile
from nirc.passes.lower import lower
from nirc.passes.normalize import Normalize
from nirc.passes.partition import Partition, Place
from nirc.passes.validate import Validate, ValidateResources


def load_source(
    path: str, dt: float | None = None, convention: str = "nir"
) -> tuple[Graph, np.ndarray | None]:
    """Read a ``model.pt`` or ``.nir`` file into IR; returns (graph, calibration raster or None)."""
    if not os.path.isfile(path):
        raise NircError(f"{path}: no such file")
    if path.endswith(".nir") or path.endswith(".h5") or path.endswith(".hdf5"):
        from nirc.nir_io import read_nir

        return read_nir(path, dt=dt, convention=convention), None
    from nirc.frontend import model_to_graph
    from nirc.modelfile import load_model

    if dt is not None:
        raise NircError("--dt applies to .nir files only; a model.pt records its own time step")
    model = load_model(path)
    raster = (
        model.get("calibration", {}).get("raster") if isinstance(model.get("calibration"), dict) else None
    )
    return model_to_graph(model, source=path), raster


def compile_graph(
    g: Graph,
    target: str,
    chip: ChipProfile | None = None,
    calibration_raster=None,
    fixedpoint_options: dict | None = None,
) -> Artifact:
    if target not in TARGETS:
        raise NircError(f"unknown target {target!r}; valid targets: {', '.join(TARGETS)}")
    ctx = CompileContext(target=target, chip=chip or chip_profile())
    if calibration_raster is not None:
        ctx.calibration["raster"] = calibration_raster
    passes = [Validate(), Normalize(), Calibrate()]
    if target == "fixedpoint":
        from nirc.passes.quantize import Quantize

        passes.append(Quantize(**(fixedpoint_options or {})))
    passes += [Partition(), ValidateResources(), Place()]
    g = run_passes(g, passes, ctx)
    art = lower(g, ctx)
    if target == "onnx":
        from nirc.onnx_export import attach_onnx

        attach_onnx(art)
    return art


def compile_file(
    path: str, target: str, chip: ChipProfile | None = None, dt: float | None = None, convention: str = "nir"
) -> Artifact:
    g, raster = load_source(path, dt=dt, convention=convention)
    return compile_graph(g, target, chip, raster)
