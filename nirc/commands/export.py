"""`nirc export`: a model.pt's spiking part as a standard NIR graph."""

from __future__ import annotations

from nirc.frontend import load_model_graph
from nirc.nir_io import write_nir
from nirc.outputs import check_outputs


def run_export_command(model: str, output: str) -> None:
    check_outputs([(output, "-o")], [model])
    g = load_model_graph(model)
    write_nir(g, output)
    print(
        f"wrote {output}: NIR graph of {sum(p.size for p in g.populations.values())} LIF neurons "
        f"(dt {g.discretization.dt:g} s in metadata; the host readout is not part of NIR)"
    )
