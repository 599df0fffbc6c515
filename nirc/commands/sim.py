"""`nirc sim`: an artifact's spiking part on a [steps, inputs] 0/1 raster → a trace .npz."""

from __future__ import annotations

import os

import numpy as np

from backends.registry import load_executor
from nirc.artifact import load_artifact
from nirc.atomic import atomic_write
from nirc.errors import NircError
from nirc.outputs import check_outputs
from nirc.targets import target_spec

SIM_DEFAULTS = {"dtype": "float64"}
"""A trace is a reference: the torch target runs in float64 unless --dtype says otherwise."""


def load_raster(path: str) -> np.ndarray:
    """The ``--input`` raster: one plain ``.npy`` array; anything else is named for what it is."""
    if not os.path.isfile(path):
        raise NircError(f"{path}: no such raster file" if not os.path.isdir(path) else f"{path}: is a folder")
    try:
        raster = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 (numpy raises many types on garbage; never leak them)
        raise NircError(
            f"{path}: not a readable .npy raster ({type(e).__name__}: {str(e).splitlines()[0][:160]})"
        ) from None
    if isinstance(raster, np.lib.npyio.NpzFile):
        with raster:
            names = ", ".join(raster.files[:8]) + (" ..." if len(raster.files) > 8 else "")
        raise NircError(
            f"{path}: is a .npz archive (arrays: {names or 'none'}); --input takes one .npy array "
            "[steps, inputs] of 0/1 (np.save('raster.npy', r))"
        )
    return raster


def run_sim_command(artifact: str, raster_path: str, output: str, options: dict | None = None) -> None:
    """``options``: executor options the user set (None values: not set); an option the artifact's
    target does not take is an error, not silently dropped."""
    check_outputs([(output, "-o")], [artifact, raster_path])
    art = load_artifact(artifact)
    given = {k: v for k, v in (options or {}).items() if v is not None}
    accepted = target_spec(art.target).options
    for k in given:
        if k not in accepted:
            raise NircError(
                f"--{k} applies to targets that take it ({', '.join(_targets_with(k))}); "
                f"{artifact} is a {art.target} artifact"
            )
    raster = load_raster(raster_path)
    defaults = {k: v for k, v in SIM_DEFAULTS.items() if k in accepted and k not in given}
    ex = load_executor(art, **defaults, **given)
    out = ex.run_raster(raster)
    pops = art.population_names()
    arrays = {}
    for k, v in out.items():
        kind, _ = k.split("/", 1)
        arrays[kind if len(pops) == 1 else k] = v
        if len(pops) == 1 and kind == "spikes":
            arrays[k] = v
    atomic_write(output, lambda f: np.savez_compressed(f, **arrays))
    total = sum(int(v.sum()) for k, v in out.items() if k.startswith("spikes/"))
    print(f"wrote {output}: {len(raster)} steps, {total} spikes ({art.target})")


def _targets_with(option: str) -> list[str]:
    from nirc.targets import TARGETS

    return [t.name for t in TARGETS.values() if option in t.options]
