"""Design rules as a list of named checks (nengo-loihi / Rockpool style).

Every check returns the violations it finds; ``validate`` runs them all and raises one
``DesignRuleError`` listing every violation. Messages name the node, the quantity, its value
and the limit, and say what to change.
"""

from __future__ import annotations

from collections.abc import Callable

import networkx as nx
import numpy as np

from nirc.errors import DesignRuleError
from nirc.ir import Graph
from nirc.loihi1 import MIN_DECAY_I, VTH_MAX
from nirc.passes.base import CompileContext
from nirc.sparse import nonzero_coords
from nirc.targets import target_spec

Check = Callable[[Graph, CompileContext], list[str]]


def check_connection_shapes(g: Graph, ctx: CompileContext) -> list[str]:
    out = []
    for c in g.connections.values():
        if c.src not in g.inputs and c.src not in g.populations:
            out.append(f"{c.name}: source {c.src!r} is not an input or population")
            continue
        if c.dst not in g.populations:
            out.append(f"{c.name}: target {c.dst!r} is not a population")
            continue
        want = (g.populations[c.dst].size, g.source_size(c.src))
        if c.weight.shape != want:
            out.append(f"{c.name}: weight shape {c.weight.shape} does not match {c.dst} x {c.src} = {want}")
    return out


def check_decays(g: Graph, ctx: CompileContext) -> list[str]:
    out = []
    for p in g.populations.values():
        for q in ("delta_i", "delta_v"):
            a = getattr(p, q)
            lo, hi = (MIN_DECAY_I, 1.0) if q == "delta_i" and target_spec(ctx.target).integer else (0.0, 1.0)
            bad = (a < lo) | (a > hi) if lo > 0 else (a < 0) | (a > hi)
            if np.any(bad):
                out.append(
                    f"{p.name}: {q} = {a[bad][0]:.6g} is outside [{lo:.6g}, {hi}] "
                    f"({int(bad.sum())} neuron(s)); the discrete update needs 0 ≤ δ ≤ 1"
                )
    return out


def check_thresholds(g: Graph, ctx: CompileContext) -> list[str]:
    out = []
    for p in g.populations.values():
        if np.any(p.v_th <= 0) and target_spec(ctx.target).integer:
            out.append(
                f"{p.name}: v_th = {p.v_th.min():.6g} must be > 0 on fixed point (vth ∈ [0, {VTH_MAX}])"
            )
    return out


def check_fixedpoint_inputs(g: Graph, ctx: CompileContext) -> list[str]:
    if not target_spec(ctx.target).integer:
        return []
    return [
        f"{i.name}: input kind {i.kind!r} injects currents, but fixed-point cores take spikes only; "
        "use --encoding delta or rate, or a float target"
        for i in g.inputs.values()
        if i.kind != "spikes"
    ]


def check_reachable(g: Graph, ctx: CompileContext) -> list[str]:
    nxg = g.to_networkx()
    reach: set[str] = set()
    for i in g.inputs:
        reach |= nx.descendants(nxg, i)
    return [
        f"{p}: population receives no input (not reachable from any input)"
        for p in g.populations
        if p not in reach
    ]


def check_host(g: Graph, ctx: CompileContext) -> list[str]:
    h = g.host
    if h is None:
        return []
    out = []
    win = g.populations.get(h.window_population)
    if win is None:
        return [f"host: window population {h.window_population!r} does not exist"]
    n_in = win.size + (h.dof if h.prev_torque else 0)
    if h.layers and h.layers[0][0].shape[1] != n_in:
        out.append(
            f"host readout: first layer takes {h.layers[0][0].shape[1]} inputs, expected {n_in} "
            f"({win.size} counts + {h.dof if h.prev_torque else 0} previous torques)"
        )
    if h.layers and h.layers[-1][0].shape[0] != h.dof:
        out.append(
            f"host readout: last layer gives {h.layers[-1][0].shape[0]} outputs, expected {h.dof} joints"
        )
    ch = sum(i.size for i in g.inputs.values())
    if ch != 2 * 3 * h.dof:
        out.append(f"host encoder: {ch} input channels, expected 2 x 3 x {h.dof} = {6 * h.dof}")
    return out


def _core_members(g: Graph):
    """(core id, population, neuron indices) for every core after partitioning."""
    for p in g.populations.values():
        if p.core is None:
            continue
        for c in np.unique(p.core):
            yield int(c), p, np.flatnonzero(p.core == c)


def check_core_limits(g: Graph, ctx: CompileContext) -> list[str]:
    """Per-core neurons, input axons, output axons, synaptic memory; cores per chip."""
    chip = ctx.chip
    if (
        chip is None
        or not target_spec(ctx.target).integer
        or all(p.core is None for p in g.populations.values())
    ):
        return []
    out = []
    cores: dict[int, dict] = {}
    for c, p, idx in _core_members(g):
        info = cores.setdefault(c, {"neurons": 0, "sources": set(), "synapses": 0, "names": set()})
        info["neurons"] += len(idx)
        info["names"].add(p.name)
        for conn in g.incoming(p.name):
            _, cols = nonzero_coords(conn.weight[idx])
            info["sources"] |= {(conn.src, int(j)) for j in np.unique(cols)}
            info["synapses"] += int(cols.size)
            if conn.bias is not None:
                info["sources"].add((f"{conn.name}.bias", 0))
    # output axons: distinct destination cores per neuron and connection, summed per source core
    from nirc.passes.partition import output_axons_per_core

    out_axons: dict[int, int] = {}
    for conn in g.connections.values():
        src = g.populations.get(conn.src)
        if src is None or src.core is None or g.populations[conn.dst].core is None:
            continue
        per = output_axons_per_core(src.core, g.populations[conn.dst].core, conn.weight)
        for c in np.unique(src.core):
            out_axons[int(c)] = out_axons.get(int(c), 0) + int(per[c])
    for c, info in sorted(cores.items()):
        names = "/".join(sorted(info["names"]))
        tag = f"{names} (core {c})"
        if info["neurons"] > chip.max_neurons_per_core:
            out.append(
                f"{tag}: neurons ({info['neurons']}) exceed the per-core limit "
                f"({chip.max_neurons_per_core}); raise --max-neurons-per-core or let the partitioner split"
            )
        if len(info["sources"]) > chip.max_input_axons:
            out.append(
                f"{tag}: input axons ({len(info['sources'])}) exceed the per-core limit "
                f"({chip.max_input_axons}); split the population or raise --max-input-axons"
            )
        if info["synapses"] > chip.max_synapses_per_core:
            kib = info["synapses"] * chip.bits_per_synapse / 8 / 1024
            out.append(
                f"{tag}: synaptic memory ({kib:.1f} KiB, {info['synapses']} synapses) exceeds the "
                f"per-core limit ({chip.synaptic_memory_bytes / 1024:.0f} KiB); split the population or "
                "raise --synaptic-memory"
            )
        if out_axons.get(c, 0) > chip.max_output_axons:
            out.append(
                f"{tag}: output axons ({out_axons[c]}) exceed the per-core limit "
                f"({chip.max_output_axons}); raise --max-output-axons"
            )
    chips = chip.chips_for(len(cores))  # cores beyond one chip's fill further chips
    if chips > chip.max_chips:
        out.append(
            f"chip: cores used ({len(cores)}) need {chips} chips of {chip.max_cores} cores, more than "
            f"the limit ({chip.max_chips}); raise --max-chips or --max-cores"
        )
    return out


PRE_CHECKS: list[Check] = [
    check_connection_shapes,
    check_decays,
    check_thresholds,
    check_fixedpoint_inputs,
    check_reachable,
    check_host,
]
POST_PARTITION_CHECKS: list[Check] = [check_core_limits]


def run_checks(g: Graph, ctx: CompileContext, checks: list[Check]) -> None:
    violations: list[str] = []
    for check in checks:
        violations += check(g, ctx)
    if violations:
        raise DesignRuleError(violations)


class Validate:
    name = "validate"
    requires: frozenset[str] = frozenset()
    ensures = frozenset({"valid"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        run_checks(g, ctx, PRE_CHECKS)
        g.reports[self.name] = {"checks": [c.__name__ for c in PRE_CHECKS], "violations": 0}
        return g


class ValidateResources:
    name = "validate_resources"
    requires = frozenset({"partitioned"})
    ensures = frozenset({"fits_chip"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        run_checks(g, ctx, POST_PARTITION_CHECKS)
        g.reports[self.name] = {"checks": [c.__name__ for c in POST_PARTITION_CHECKS], "violations": 0}
        return g
