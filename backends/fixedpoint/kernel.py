"""The compiled, event-driven fixed-point kernel: DESIGN §3 for a whole raster in one call.

:class:`KernelCore` runs the integer step of :mod:`backends.fixedpoint.core` (whose vectorised
numpy :class:`~backends.fixedpoint.core.FixedPointCore` stays the readable reference) with every
step of the raster inside compiled code: per step one pass over the neurons (current decay, wrap,
voltage decay, bias, clip, threshold, reset, refractory) and one pass over the sources that fired
(inputs presented now, neurons that just spiked) along their synapses, stored source-major
(CSR fan-out by source). The work per step is therefore O(neurons + delivered synapses), not
O(neurons × sources), and no Python runs per step.

Per-connection exponents (DESIGN §3 step 1): a connection with e ≥ 0 is linear, its mantissas
are stored pre-shifted (``w << e``) and summed straight into the destination's pending input; a
connection with e < 0 floors its *sum*, so it keeps its own accumulator per destination (its
always-on bias channel included), folded into the pending input with one arithmetic shift after
the step's sources are delivered.

Counters follow one rule for every target (DESIGN §4): a source that fires at step t (a
population spike, a nonzero input presented at t, every always-on bias channel at every step)
costs its number of nonzero synapses in synaptic operations at t; a neuron update at t is active
when the neuron receives at least one synaptic event at t (a nonzero synapse whose source fired
at t−1; bias channels from t ≥ 1) or spikes at t.

Why numba: it is the field's usual JIT for numerical Python (Brian2, NEST's tooling, Lava's
own CPU models lean on the same LLVM stack), it ships as wheels so installing nirc needs no C
toolchain, and ``cache=True`` stores the compiled machine code next to this module, so only the
first process on a machine pays the compilation; later processes load it (a fixed start-up cost
of numba's runtime, measured by ``tools/bench_fixedpoint.py``). The kernel is compiled for one
signature only (int64 state, int32 synapse tables), so there is one cache entry.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import scipy.sparse as sp
from numba import njit

from backends.fixedpoint.core import (
    ACT_SHIFT,
    DECAY_SHIFT,
    DECAY_UNITY,
    U_WRAP,
    V_LIMIT,
    VTH_SHIFT,
    FixedPointCore,
    IntNetwork,
    PopState,
)
from nirc.energy import Counters
from nirc.errors import NircError

# totals the kernel accumulates, in this order, in its int64 ``totals`` vector
_TOTALS = ("wraps", "clips", "spikes", "synops", "updates_active", "input_spikes", "hops_ew", "hops_ns")


@njit(cache=True, nogil=True)
def run_steps(
    steps,
    decay_u,
    decay_v,
    bias,
    threshold,
    refr_len,
    spiking,
    u,
    v,
    refr,
    acc,
    recv,
    const_pending,
    const_recv,
    f_bias,
    f_dst0,
    f_off,
    f_n,
    f_shift,
    syn_ptr,
    syn_slot,
    syn_dst,
    syn_w,
    n_inputs,
    in_ptr,
    in_src,
    in_val,
    fan_out,
    hops_ew,
    hops_ns,
    bias_synops,
    src_count,
    n_spikes,
    n_active,
    fired,
    rec_spikes,
    rec_u,
    rec_v,
    totals,
):
    """``steps`` chip steps of the integer network; state arrays are updated in place.

    State: ``u``, ``v``, ``refr`` [N]; ``acc`` [N + F]: the first N entries are the pending
    input a[t+1] (after the shifts), the rest the floored connections' accumulators (holding
    their bias channel between steps); ``recv`` [N]: 1 where a synaptic event is in flight.
    Synapses of global source j (inputs first, then neurons) are ``syn_ptr[j]:syn_ptr[j+1]``
    with accumulator slot, destination neuron and (pre-shifted) mantissa. Input events of step
    t are ``in_ptr[t]:in_ptr[t+1]`` (source, payload). ``rec_u``/``rec_v`` have 0 rows when u
    and v are not recorded.
    """
    n = u.shape[0]
    record_uv = rec_u.shape[0] > 0
    n_floored = f_dst0.shape[0]
    wraps = 0
    clips = 0
    n_spk = 0
    synops = 0
    active = 0
    in_spikes = 0
    h_ew = 0
    h_ns = 0
    for t in range(steps):
        # ---- neurons: steps 2-6 of DESIGN §3 for a[t] = acc[i] (sent at t-1)
        nf = 0
        for i in range(n):
            x = u[i] * decay_u[i]
            x = -((-x) >> DECAY_SHIFT) if x < 0 else x >> DECAY_SHIFT  # round toward zero
            x += acc[i] << ACT_SHIFT
            if x > U_WRAP:
                x -= 2 * U_WRAP
                wraps += 1
            elif x <= -U_WRAP:
                x += 2 * U_WRAP
                wraps += 1
            u[i] = x
            s = False
            if refr[i] > 0:
                y = 0
                refr[i] -= 1
            else:
                y = v[i] * decay_v[i]
                y = -((-y) >> DECAY_SHIFT) if y < 0 else y >> DECAY_SHIFT
                y += x + bias[i]
                if y > V_LIMIT:
                    y = V_LIMIT
                    clips += 1
                elif y < -V_LIMIT:
                    y = -V_LIMIT
                    clips += 1
                if spiking[i] and y > threshold[i]:
                    s = True
                    y = 0
                    refr[i] = refr_len[i]
            v[i] = y
            if s:
                fired[nf] = i
                nf += 1
                n_spikes[i] += 1
            if s or recv[i]:
                n_active[i] += 1
                active += 1
            rec_spikes[t, i] = s
            if record_uv:
                rec_u[t, i] = x
                rec_v[t, i] = y
            # what is sent at this step arrives at t+1: the always-on channels first
            acc[i] = const_pending[i]
            recv[i] = const_recv[i]
        n_spk += nf
        synops += bias_synops
        # ---- inputs presented at t
        for e in range(in_ptr[t], in_ptr[t + 1]):
            j = in_src[e]
            p = in_val[e]
            src_count[j] += 1
            in_spikes += 1
            synops += fan_out[j]
            h_ew += hops_ew[j]
            h_ns += hops_ns[j]
            for k in range(syn_ptr[j], syn_ptr[j + 1]):
                acc[syn_slot[k]] += syn_w[k] * p
                recv[syn_dst[k]] = 1
        # ---- spikes of t
        for q in range(nf):
            j = n_inputs + fired[q]
            src_count[j] += 1
            synops += fan_out[j]
            h_ew += hops_ew[j]
            h_ns += hops_ns[j]
            for k in range(syn_ptr[j], syn_ptr[j + 1]):
                acc[syn_slot[k]] += syn_w[k]
                recv[syn_dst[k]] = 1
        # ---- floored connections: shift each destination's sum once (floor), restart at the bias
        for c in range(n_floored):
            d0 = f_dst0[c]
            off = f_off[c]
            sh = f_shift[c]
            for m in range(f_n[c]):
                acc[d0 + m] += acc[off + m] >> sh
                acc[off + m] = f_bias[off + m - n]
    totals[0] += wraps
    totals[1] += clips
    totals[2] += n_spk
    totals[3] += synops
    totals[4] += active
    totals[5] += in_spikes
    totals[6] += h_ew
    totals[7] += h_ns


class KernelCore(FixedPointCore):
    """:class:`~backends.fixedpoint.core.FixedPointCore` on the compiled kernel: same constructor
    arguments (``sparse`` and ``chunk_steps`` are accepted and ignored: the synapse tables are
    always source-major and a raster runs in one call), same ``run``/``step``/``state``/counters,
    bit-identical traces. The partition bookkeeping (core ids, mesh hops per source, fan-outs) is
    the reference's own.

    ``non_spiking``: populations that run DESIGN §3 steps 1–3 only (no threshold, no reset, no
    spike; their v is the readout), e.g. a trained SNN's leaky-integrator output.
    """

    def __init__(
        self,
        net: IntNetwork,
        cores: Mapping[str, np.ndarray] | None = None,
        core_positions: np.ndarray | None = None,
        sparse: bool | str = "auto",
        chunk_steps: int = 0,
        non_spiking: Iterable[str] = (),
    ):
        # the reference's float-path setup is not needed; only its counting setup is shared
        self.net = net
        self.chunk_steps = 0
        non_spiking = set(non_spiking)
        unknown = non_spiking - set(net.populations)
        if unknown:
            raise NircError(f"non_spiking names unknown populations: {sorted(unknown)}")
        self._setup_counting(cores, core_positions)
        self._build_tables(non_spiking)
        self.counters = Counters()
        self.reset()
        self.reset_counters()

    # ----- tables -------------------------------------------------------------------------------
    def _build_tables(self, non_spiking: set[str]) -> None:
        net = self.net
        n = net.n_neurons
        pops = list(net.populations.values())

        def cat(f) -> np.ndarray:
            parts = [np.broadcast_to(f(p), p.size) for p in pops]
            return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

        self._decay_u = cat(lambda p: DECAY_UNITY - (p.du + 1))
        self._decay_v = cat(lambda p: DECAY_UNITY - p.dv)
        self._bias = cat(lambda p: p.bias)
        self._threshold = cat(lambda p: p.vth << VTH_SHIFT)
        self._refr_len = cat(lambda p: p.refractory)
        self._spiking = cat(lambda p: p.name not in non_spiking).astype(np.uint8)

        # global sources: input channels (in net.inputs order), then neurons
        self._in_offset: dict[str, int] = {}
        k = 0
        for name, size in net.inputs.items():
            self._in_offset[name] = k
            k += size
        self._n_inputs = k
        n_src = k + n

        def src_offset(name: str) -> int:
            return self._in_offset[name] if name in net.inputs else k + net.offsets[name]

        const_pending = np.zeros(n, np.int64)
        const_recv = np.zeros(n, np.uint8)
        f_dst0, f_off, f_n, f_shift, f_bias = [], [], [], [], []
        srcs, slots, dsts, ws = [], [], [], []
        off = n  # floored accumulators follow the N pending entries
        self._bias_nonzero = np.zeros(n, np.int64)  # bias channels reaching each neuron
        for c in net.connections.values():
            d0 = net.offsets[c.dst]
            n_dst = net.populations[c.dst].size
            coo = sp.coo_matrix(c.weight)
            rows = coo.row.astype(np.int64)
            if c.exp >= 0:
                slot = d0 + rows
                w = coo.data.astype(np.int64) << c.exp
            else:
                slot = off + rows
                w = coo.data.astype(np.int64)
            srcs.append(src_offset(c.src) + coo.col.astype(np.int64))
            slots.append(slot)
            dsts.append(d0 + rows)
            ws.append(w)
            b = np.zeros(n_dst, np.int64) if c.bias is None else c.bias.astype(np.int64)
            const_recv[d0 : d0 + n_dst] |= (b != 0).astype(np.uint8)
            self._bias_nonzero[d0 : d0 + n_dst] += b != 0
            if c.exp >= 0:
                const_pending[d0 : d0 + n_dst] += b << c.exp
            else:
                f_dst0.append(d0)
                f_off.append(off)
                f_n.append(n_dst)
                f_shift.append(-c.exp)
                f_bias.append(b)
                off += n_dst
        src = np.concatenate(srcs) if srcs else np.zeros(0, np.int64)
        order = np.argsort(src, kind="stable")
        self._syn_ptr = np.zeros(n_src + 1, np.int64)
        np.cumsum(np.bincount(src, minlength=n_src), out=self._syn_ptr[1:])
        cat_or_empty = lambda xs: np.concatenate(xs) if xs else np.zeros(0, np.int64)  # noqa: E731
        self._syn_slot = cat_or_empty(slots)[order].astype(np.int32)
        self._syn_dst = cat_or_empty(dsts)[order].astype(np.int32)
        w = cat_or_empty(ws)[order]
        if w.size and np.abs(w).max() >= 1 << 31:
            raise NircError("fixed-point kernel: a shifted weight mantissa exceeds int32")  # not reachable in range
        self._syn_w = w.astype(np.int32)
        self._const_pending = const_pending
        self._const_recv = const_recv
        self._f_dst0 = np.asarray(f_dst0, np.int64)
        self._f_off = np.asarray(f_off, np.int64)
        self._f_n = np.asarray(f_n, np.int64)
        self._f_shift = np.asarray(f_shift, np.int64)
        self._f_bias = cat_or_empty(f_bias).astype(np.int64)
        self._n_acc = off

        # per-source counting tables from the reference's bookkeeping
        self._fan_out_g = np.zeros(n_src, np.int64)
        self._hops_ew_g = np.zeros(n_src, np.int64)
        self._hops_ns_g = np.zeros(n_src, np.int64)
        for name, f in self._fan_out.items():
            o = src_offset(name)
            self._fan_out_g[o : o + net.source_size(name)] = f
        for name, (ew, ns) in self._hops.items():
            o = src_offset(name)
            self._hops_ew_g[o : o + ew.size] = ew
            self._hops_ns_g[o : o + ns.size] = ns
        self._src_offset = src_offset

    # ----- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Zero the neuron state (u, v, refractory, in-flight synaptic input); counters are kept."""
        n = self.net.n_neurons
        self._u = np.zeros(n, np.int64)
        self._v = np.zeros(n, np.int64)
        self._refr = np.zeros(n, np.int64)
        self._acc = np.zeros(self._n_acc, np.int64)
        self._acc[n:] = self._f_bias
        self._recv = np.zeros(n, np.uint8)
        self._fired = np.zeros(n, np.int64)

    def reset_counters(self) -> None:
        super().reset_counters()
        self._src_count = np.zeros(self._fan_out_g.size, np.int64)
        self._totals = np.zeros(len(_TOTALS), np.int64)
        self._steps_since_reset = 0

    @property
    def state(self) -> dict[str, PopState]:
        """The state per population, as integers (a copy)."""
        out = {}
        for p in self.net.populations:
            s = self.net.slice(p)
            out[p] = PopState(self._u[s].copy(), self._v[s].copy(), self._refr[s].copy(), self._acc[s].copy())
        return out

    def per_core_counters(self) -> dict[str, np.ndarray]:
        # synops at the destination: each fired source's nonzero synapses, plus the bias channels
        incoming = self._bias_nonzero * self.counters.steps
        for c in self.net.connections.values():
            o = self._src_offset(c.src)
            cnt = self._src_count[o : o + self.net.source_size(c.src)]
            incoming[self.net.slice(c.dst)] += (self._nonzero[c.name] @ cnt.astype(np.float64)).round().astype(
                np.int64
            )
        self._per_neuron["synops_in"][:] = incoming
        return super().per_core_counters()

    # ----- running ------------------------------------------------------------------------------
    def _input_events(self, rasters: dict[str, np.ndarray], steps: int) -> tuple[np.ndarray, ...]:
        """Nonzero raster entries as (per-step pointer, global source, payload)."""
        if not rasters:
            return np.zeros(steps + 1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
        if len(rasters) == 1:
            (name, r), = rasters.items()
            t, ch = np.nonzero(r)
            src = ch.astype(np.int64) + self._in_offset[name]
            val = r[t, ch].astype(np.int64)
        else:
            ts, srcs, vals = [], [], []
            for name, r in rasters.items():
                t, ch = np.nonzero(r)
                ts.append(t)
                srcs.append(ch.astype(np.int64) + self._in_offset[name])
                vals.append(r[t, ch].astype(np.int64))
            t = np.concatenate(ts)
            order = np.argsort(t, kind="stable")
            t, src, val = t[order], np.concatenate(srcs)[order], np.concatenate(vals)[order]
        ptr = np.zeros(steps + 1, np.int64)
        np.cumsum(np.bincount(t, minlength=steps), out=ptr[1:])
        return ptr, src, val

    def run(self, raster=None, record_uv: bool = True, steps: int | None = None) -> dict[str, np.ndarray]:
        """Run the raster (array [steps, channels] for a single input, else a dict per input).

        Returns ``{"spikes/<P>": bool [steps, n]}`` and, with ``record_uv``, ``"u/<P>"``,
        ``"v/<P>"`` (int32: the registers are 24 bits wide; after the step, v after the reset).
        """
        rasters, total = self._inputs(raster, steps)
        n = self.net.n_neurons
        in_ptr, in_src, in_val = self._input_events(rasters, total)
        spikes = np.zeros((total, n), dtype=np.bool_)
        rows = total if record_uv else 0
        rec_u = np.zeros((rows, n), np.int32)
        rec_v = np.zeros((rows, n), np.int32)
        before = self._totals.copy()
        run_steps(
            total,
            self._decay_u,
            self._decay_v,
            self._bias,
            self._threshold,
            self._refr_len,
            self._spiking,
            self._u,
            self._v,
            self._refr,
            self._acc,
            self._recv,
            self._const_pending,
            self._const_recv,
            self._f_bias,
            self._f_dst0,
            self._f_off,
            self._f_n,
            self._f_shift,
            self._syn_ptr,
            self._syn_slot,
            self._syn_dst,
            self._syn_w,
            self._n_inputs,
            in_ptr,
            in_src,
            in_val,
            self._fan_out_g,
            self._hops_ew_g,
            self._hops_ns_g,
            self._bias_synops_per_step,
            self._src_count,
            self._per_neuron["spikes"],
            self._per_neuron["active"],
            self._fired,
            spikes,
            rec_u,
            rec_v,
            self._totals,
        )
        d = (self._totals - before).tolist()
        c = self.counters
        c.steps += total
        c.wraps += d[0]
        c.clips += d[1]
        c.spikes += d[2]
        c.synops += d[3]
        c.updates_active += d[4]
        c.updates_inactive += total * n - d[4]
        c.input_spikes += d[5]
        c.hops_ew += d[6]
        c.hops_ns += d[7]
        out: dict[str, np.ndarray] = {}
        for p in self.net.populations:
            s = self.net.slice(p)
            out[f"spikes/{p}"] = spikes[:, s]
            if record_uv:
                out[f"u/{p}"] = rec_u[:, s]
                out[f"v/{p}"] = rec_v[:, s]
        return out
