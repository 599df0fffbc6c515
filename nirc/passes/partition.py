"""partition + place: map neurons onto cores and cores onto a 2-D mesh (DESIGN §3).

partition: per population, recursive Kernighan–Lin bisection (networkx) of the neuron graph
whose edge weights are the spike traffic measured in the calibration run, until every part
fits the core limits (neurons, synapses, input axons). Strongly connected, busy neurons stay
together, which keeps inter-core traffic low. Spikes are identical whatever the partition;
only the hop counters change.

place: cores on a near-square mesh in partition order (bisection order keeps related cores
adjacent); hops are Manhattan distances, east-west and north-south counted apart.
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from nirc.energy.events import Synapses, hops_per_spike, mesh_positions
from nirc.ir import Graph
from nirc.passes.base import CompileContext
from nirc.sparse import issparse, nonzero_coords, unique_keys

# Kernighan–Lin bisection for populations up to this size; larger ones are split by grid order
# (Z-order of their coordinates when they have them) at every level (see split_until_fits):
# networkx's KL is pure Python, and on a 10,000-neuron liquid its ~340 calls on 1,000–2,000-neuron
# pieces took 40 of the 50 s of partitioning
KL_MAX_NODES = 2048
REFINE_STEPS = 6  # bisection steps towards the fewest cores whose output axons fit (large populations)


def morton_order(positions: np.ndarray) -> np.ndarray:
    """The neurons in Z-order (Morton order) of their coordinates: every contiguous range of it
    is a spatially compact piece (for a liquid on a grid, near-cubic blocks rather than the slabs
    of index order). Coordinates are ranked per axis first, so any float positions work."""
    pos = np.asarray(positions, dtype=np.float64)
    code = np.zeros(len(pos), dtype=np.uint64)
    for axis in range(pos.shape[1]):
        rank = np.unique(pos[:, axis], return_inverse=True)[1].astype(np.uint64).reshape(-1)
        for bit in range(int(rank.max(initial=0)).bit_length()):
            code |= ((rank >> np.uint64(bit)) & np.uint64(1)) << np.uint64(bit * pos.shape[1] + axis)
    return np.argsort(code, kind="stable").astype(np.int64)


def _submatrix(w, idx: np.ndarray):
    """Rows and columns ``idx`` of a square dense or CSR matrix."""
    return w[idx][:, idx] if issparse(w) else w[np.ix_(idx, idx)]


def _traffic_edges(idx: np.ndarray, w_rec, rate: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges (a < b, positions in ``idx``) and their spike traffic: the rate of each
    presynaptic side of every nonzero synapse between the two, summed both ways."""
    post, pre = nonzero_coords(_submatrix(w_rec, idx))
    traffic = rate[idx][pre]
    a, b = np.minimum(post, pre), np.maximum(post, pre)
    keep = a != b
    a, b, traffic = a[keep], b[keep], traffic[keep]
    key = a * len(idx) + b
    uniq, inv = np.unique(key, return_inverse=True)
    total = np.bincount(inv, weights=traffic, minlength=uniq.size)
    ua, ub = np.divmod(uniq, len(idx))
    on = total > 0
    return ua[on], ub[on], total[on]


def _traffic_graph(idx: np.ndarray, edges: tuple[np.ndarray, np.ndarray, np.ndarray]) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(idx.tolist())
    a, b, wt = edges
    g.add_weighted_edges_from(zip(idx[a].tolist(), idx[b].tolist(), (wt + 1e-3).tolist(), strict=True))
    return g


def _fits(idx: np.ndarray, incoming: list, chip) -> bool:
    if len(idx) > chip.max_neurons_per_core:
        return False
    syn = axons = 0
    for w in incoming:
        _, cols = nonzero_coords(w[idx])
        syn += cols.size
        axons += unique_keys(cols, w.shape[1]).size
    return syn <= chip.max_synapses_per_core and axons <= chip.max_input_axons


def split_until_fits(
    idx: np.ndarray,
    w_rec,
    rate,
    incoming,
    chip,
    seed: int = 0,
    parts: int | None = None,
    use_kl: bool = True,
) -> list[np.ndarray]:
    """Split ``idx`` into ``parts`` (default ⌈size / max neurons per core⌉) traffic-aware pieces by
    recursive Kernighan–Lin bisection with size-preserving swaps (``use_kl``; else, and above
    :data:`KL_MAX_NODES`, by grid order); a piece that still breaks a core limit (synapses, input
    axons) is split further."""
    if parts is None:
        parts = max(1, -(-len(idx) // chip.max_neurons_per_core))
    if len(idx) <= 1 or (parts == 1 and _fits(idx, incoming, chip)):
        return [idx]
    parts = max(parts, 2)
    k_a = parts // 2
    size_a = int(round(len(idx) * k_a / parts))
    if len(idx) > KL_MAX_NODES or not use_kl:
        # Kernighan–Lin is quadratic; neurons are numbered in grid order and connect by distance,
        # so contiguous index ranges are already spatially compact pieces.
        return split_until_fits(
            idx[:size_a], w_rec, rate, incoming, chip, seed, k_a, use_kl
        ) + split_until_fits(idx[size_a:], w_rec, rate, incoming, chip, seed, parts - k_a, use_kl)
    no_edges = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    g = _traffic_graph(idx, no_edges if w_rec is None else _traffic_edges(idx, w_rec, rate))
    init = (set(idx[:size_a].tolist()), set(idx[size_a:].tolist()))  # index order ≈ grid order: local
    a, b = nx.community.kernighan_lin_bisection(g, partition=init, weight="weight", seed=seed)
    a, b = np.array(sorted(a)), np.array(sorted(b))
    if len(a) != size_a:  # networkx does not promise to return the halves in the order given
        a, b = b, a
    return split_until_fits(a, w_rec, rate, incoming, chip, seed, k_a, use_kl) + split_until_fits(
        b, w_rec, rate, incoming, chip, seed, parts - k_a, use_kl
    )


class Partition:
    name = "partition"
    requires = frozenset({"calibrated"})
    ensures = frozenset({"partitioned"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        next_core = 0
        rep = {"populations": {}}
        for p in g.populations.values():
            incoming = [c.weight for c in g.incoming(p.name)]
            rec = [c.weight for c in g.incoming(p.name) if c.src == p.name]
            w_rec = None
            for w in rec:  # (abs: two recurrent connections never cancel into "no synapse")
                w_rec = abs(w) if w_rec is None else w_rec + abs(w)
            rate = ctx.calibration.get(p.name, {}).get("spike_counts", np.zeros(p.size)).astype(np.float64)
            # a large population with coordinates is cut along its Z-order: compact blocks reach
            # fewer cores per spike (fewer output axons, fewer hops) than slabs of index order
            order = np.arange(p.size)
            if p.positions is not None and p.size > KL_MAX_NODES:
                order = morton_order(p.positions)
            own = [c.weight for c in g.connections.values() if c.src == p.name and c.dst == p.name]

            def attempt(
                want: int | None, p=p, order=order, w_rec=w_rec, rate=rate, incoming=incoming, own=own
            ):
                parts = split_until_fits(
                    order, w_rec, rate, incoming, ctx.chip, parts=want, use_kl=p.size <= KL_MAX_NODES
                )
                core = np.empty(p.size, dtype=np.int64)
                for k, part in enumerate(parts):
                    core[part] = k
                return parts, core, max_output_axons(core, own)

            limit = ctx.chip.max_output_axons
            want, failed = None, 0  # failed: the most cores of an attempt that broke the limit
            for _ in range(6):  # more, smaller cores until every core's output axons fit
                parts, core, worst = attempt(want)
                if worst <= limit or len(parts) >= p.size:
                    break
                failed = max(failed, len(parts))
                want = int(np.ceil(len(parts) * worst / limit)) + 1
                if p.size > KL_MAX_NODES:  # smaller cores reach more cores per spike: the estimate
                    want = max(want, 2 * len(parts))  # falls short; at least double, bisect back below
                want = min(p.size, want)
            if failed and worst <= limit and p.size > KL_MAX_NODES:
                # bisect between the most cores that broke the limit and the fewest that fit
                lo, hi = failed, len(parts)
                for _ in range(REFINE_STEPS):
                    if hi - lo <= max(1, hi // 50):
                        break
                    mid = (lo + hi) // 2
                    cand = attempt(mid)
                    if cand[2] <= limit and len(cand[0]) < hi:
                        (parts, core, worst), hi = cand, len(cand[0])
                    else:
                        lo = mid
            p.core = core + next_core
            rep["populations"][p.name] = {"cores": len(parts), "neurons_per_core": [len(x) for x in parts]}
            next_core += len(parts)
        rep["cores"] = next_core
        g.reports[self.name] = rep
        return g


def output_axons_per_core(src_core: np.ndarray, dst_core: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Output axons one connection needs on each source core: for every presynaptic neuron, the
    number of distinct destination cores (own core included) holding one of its targets."""
    cores = int(max(src_core.max(initial=0), dst_core.max(initial=0))) + 1
    post, pre = nonzero_coords(weight)
    # (pre, destination core) pairs
    pairs = unique_keys(pre * cores + np.asarray(dst_core, dtype=np.int64)[post], weight.shape[1] * cores)
    per_pre = np.bincount(pairs // cores, minlength=weight.shape[1])
    return np.bincount(src_core, weights=per_pre, minlength=cores).astype(np.int64)


def max_output_axons(core: np.ndarray, weights: list[np.ndarray]) -> int:
    """Largest per-core output-axon count for the population's connections onto itself."""
    if not weights:
        return 0
    return int(sum(output_axons_per_core(core, core, w) for w in weights).max(initial=0))


def spike_hops(
    g: Graph, src: str, spike_counts: np.ndarray, pos: np.ndarray, chip_shape: tuple[int, int] | None = None
) -> tuple[int, int, int]:
    """Mesh (east-west, north-south) and chip-to-chip hops for ``spike_counts`` spikes of
    population ``src`` (the rule of ``nirc.energy.events``: each spike travels once to every
    distinct other core holding one of its targets)."""
    synapses = [Synapses.of(c.src, c.dst, c.weight) for c in g.connections.values() if c.src == src]
    cores = {p.name: p.core for p in g.populations.values() if p.core is not None}
    hops = hops_per_spike(synapses, cores, pos, chip_shape).get(src)
    if hops is None:
        return 0, 0, 0
    counts = np.asarray(spike_counts, dtype=np.int64)
    return int(counts @ hops[0]), int(counts @ hops[1]), int(counts @ hops[2])


def place_cores(count: int, chip) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, tuple[int, int] | None]:
    """Mesh positions of ``count`` cores: on one chip, the near-square mesh of ``count`` cores; on
    several (more cores than one chip holds), chip by chip in partition order, each chip a
    ``chip.chip_mesh`` tile of the global mesh and the chips on a near-square grid of chips.
    Returns (positions [count, 2], chip of each core or None, chip positions [chips, 2], chip
    shape or None)."""
    chips = chip.chips_for(count) if chip is not None else 1
    if chips <= 1:
        return mesh_positions(count), None, np.zeros((1, 2), np.int64), None
    w, h = chip.chip_mesh
    ids = np.arange(count)
    chip_of, local = np.divmod(ids, chip.max_cores)
    chip_pos = mesh_positions(chips)
    pos = chip_pos[chip_of] * np.array([w, h]) + np.stack([local % w, local // w], axis=1)
    return pos.astype(np.int64), chip_of, chip_pos, (w, h)


class Place:
    name = "place"
    requires = frozenset({"partitioned"})
    ensures = frozenset({"placed"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        count = int(g.reports["partition"]["cores"])
        pos, chip_of, chip_pos, chip_shape = place_cores(count, ctx.chip)
        g.cores = {
            "count": count,
            "positions": pos.tolist(),
            "mesh": [int(pos[:, 0].max()) + 1 if count else 0, int(pos[:, 1].max()) + 1 if count else 0],
            "chips": 1 if chip_of is None else int(chip_of.max()) + 1,
        }
        if chip_of is not None:
            g.cores["chip_shape"] = list(chip_shape)
            g.cores["chip_of_core"] = chip_of.tolist()
            g.cores["chip_positions"] = chip_pos.tolist()
        ew = ns = chip_hops = 0
        for p in g.populations.values():
            counts = ctx.calibration.get(p.name, {}).get("spike_counts")
            if counts is not None:
                e, n, c = spike_hops(g, p.name, counts, pos, chip_shape)
                ew, ns, chip_hops = ew + e, ns + n, chip_hops + c
        steps = g.reports.get("calibrate", {}).get("steps", 1) or 1
        g.reports[self.name] = {
            "mesh": g.cores["mesh"],
            "calibration_hops_ew": ew,
            "calibration_hops_ns": ns,
            "calibration_hops_chip": chip_hops,
            "chips": g.cores["chips"],
            "hops_per_step": (ew + ns) / steps,
        }
        return g
