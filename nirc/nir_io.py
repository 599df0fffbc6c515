"""NIR import and export for the nirc IR (DESIGN §6).

* :func:`write_nir` / :func:`graph_to_nir` (:mod:`nirc.nir_export`): the spiking part of a graph
  as a standard NIR graph ``Input → Affine → CubaLIF ⇄ Linear → Output`` with ``dt``, the
  discretization and steps per sample in the graph's metadata.
* :func:`read_nir` / :func:`nir_to_graph` (:mod:`nirc.nir_import`): a NIR graph from nirc,
  snnTorch, Norse, ... into IR, by forward Euler on NIR's equations with an explicit dt, under a
  named convention (``nir``, ``snntorch``, ``norse``). Subgraphs are flattened by
  :mod:`nirc.nir_flatten`.

The conversion both ways, per neuron (δ are nirc's per-step decays, k the input gain)::

    δ_i = dt/τ_syn   δ_v = dt/τ_mem   b = (dt/τ_mem)·v_leak   θ_v = v_threshold   v_reset = 0
    k = (dt/τ_mem)·R·(dt/τ_syn)·w_in   (= 1 for nirc's and snnTorch's files: R = τ_mem/dt, w_in = τ_syn/dt)
"""

from nirc.nir_export import graph_to_nir, write_nir
from nirc.nir_import import CONVENTIONS, SNNTORCH_DT, SUPPORTED_NODES, load_nir, nir_to_graph, read_nir

__all__ = [
    "CONVENTIONS",
    "SNNTORCH_DT",
    "SUPPORTED_NODES",
    "graph_to_nir",
    "load_nir",
    "nir_to_graph",
    "read_nir",
    "write_nir",
]
