"""Flatten a NIR graph: nested ``NIRGraph`` nodes are inlined and their Input/Output nodes removed.

snnTorch writes a recurrent layer (``RLeaky``/``RSynaptic``) as a subgraph
``{input → lif ⇄ w_rec, lif → output}``; an edge ``("fc", "rsyn")`` into the subgraph means its
one Input node, ``("rsyn.lif", ...)`` names an inner node directly. Inner nodes are named
``<subgraph>.<node>`` (nested: ``a.b.c``). A subgraph's Input/Output nodes are identities:
every edge ``u → port → w`` becomes ``u → w``, and the port's size is kept on the new edge so
that shapes can still be checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import nir
import numpy as np

from nirc.errors import NircError


@dataclass
class Edge:
    src: str
    dst: str
    via: list[tuple[str, int]] = field(default_factory=list)  # (identity node, its size) passed on the way


@dataclass
class FlatGraph:
    """Leaf nodes by full name (top-level Input/Output included) and the edges between them."""

    nodes: dict[str, nir.NIRNode] = field(default_factory=dict)
    edges: list[Edge] = field(default_factory=list)
    identities: dict[str, int] = field(default_factory=dict)  # inner Input/Output → size
    ports: dict[str, tuple[list[str], list[str]]] = field(default_factory=dict)  # subgraph → (ins, outs)


def port_size(node: nir.NIRNode) -> int:
    """Number of values an Input/Output node passes (product of its shape)."""
    t = node.input_type if isinstance(node, nir.Input) else node.output_type
    shape = next(iter(t.values())) if t else None
    if shape is None:
        return -1
    return int(np.prod(np.asarray(shape, dtype=np.int64)))


def _resolve(flat: FlatGraph, where: str, prefix: str, name: str, role: str) -> str:
    full = prefix + str(name)
    if full in flat.ports:
        ins, outs = flat.ports[full]
        ports = ins if role == "dst" else outs
        kind = "Input" if role == "dst" else "Output"
        if len(ports) != 1:
            raise NircError(
                f"{where}: an edge names subgraph {full!r}, which has {len(ports)} {kind} nodes; "
                f"the edge must name one of them as '{full}.<node>'"
            )
        return ports[0]
    if full in flat.nodes:
        return full
    raise NircError(f"{where}: an edge names node {full!r}, which is not in the graph")


def _flatten_into(flat: FlatGraph, g: nir.NIRGraph, prefix: str, where: str) -> None:
    for name, node in g.nodes.items():
        full = prefix + str(name)
        if isinstance(node, nir.NIRGraph):
            _flatten_into(flat, node, full + ".", where)
            ins = [f"{full}.{k}" for k, n in node.nodes.items() if isinstance(n, nir.Input)]
            outs = [f"{full}.{k}" for k, n in node.nodes.items() if isinstance(n, nir.Output)]
            flat.ports[full] = (ins, outs)
            continue
        if full in flat.nodes:
            raise NircError(f"{where}: node name {full!r} occurs twice after flattening subgraphs")
        flat.nodes[full] = node
        if prefix and isinstance(node, (nir.Input, nir.Output)):
            flat.identities[full] = port_size(node)
    for e in g.edges:
        if len(e) != 2:
            raise NircError(f"{where}: edge {e!r} is not a (source, target) pair")
        flat.edges.append(
            Edge(_resolve(flat, where, prefix, e[0], "src"), _resolve(flat, where, prefix, e[1], "dst"))
        )


def flatten(g: nir.NIRGraph, where: str) -> FlatGraph:
    """Inline every subgraph of ``g`` and contract the inner Input/Output identities.

    ``where`` (the file name) prefixes error messages.
    """
    flat = FlatGraph()
    _flatten_into(flat, g, "", where)
    for ident, size in flat.identities.items():
        ins = [e for e in flat.edges if e.dst == ident and e.src != ident]
        outs = [e for e in flat.edges if e.src == ident and e.dst != ident]
        flat.edges = [e for e in flat.edges if ident not in (e.src, e.dst)]
        for a in ins:
            for b in outs:
                flat.edges.append(Edge(a.src, b.dst, [*a.via, (ident, size), *b.via]))
        del flat.nodes[ident]
    seen: set[tuple[str, str]] = set()
    for e in flat.edges:
        if (e.src, e.dst) in seen:
            raise NircError(f"{where}: edge {e.src!r} -> {e.dst!r} occurs twice (after flattening subgraphs)")
        seen.add((e.src, e.dst))
    return flat
