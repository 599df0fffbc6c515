"""`nirc compile`: a model.pt or .nir file → a .nirc artifact for one target."""

from __future__ import annotations

import os
import sys

from nirc.artifact import save_artifact
from nirc.compiler import compile_file
from nirc.inspect import short_summary
from nirc.passes.chip import ChipProfile, chip_profile


def chip_from_args(a) -> ChipProfile:
    """The chip profile named by ``--chip`` with the per-core limits the flags override."""
    return chip_profile(
        a.chip,
        max_neurons_per_core=a.max_neurons_per_core,
        max_input_axons=a.max_input_axons,
        max_output_axons=a.max_output_axons,
        synaptic_memory_bytes=a.synaptic_memory,
        max_cores=a.max_cores,
        max_chips=getattr(a, "max_chips", None),
    )


def run_compile_command(a) -> str:
    """Compile ``a.model`` for ``a.target``, write the artifact, print a summary; returns its path."""
    art = compile_file(a.model, a.target, chip=chip_from_args(a), dt=a.dt, convention=a.convention)
    out = a.output or os.path.splitext(a.model)[0] + f".{a.target}.nirc"
    save_artifact(art, out)
    for w in art.manifest.get("warnings", []):
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {out}: {short_summary(art)}")
    return out
