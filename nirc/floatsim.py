"""Float64 reference simulation of a spiking graph (DESIGN §2), written for clarity (core: the
compiler's calibration and the numpy backend both run it).

Semantics per timestep t, for each population P::

    a_P[t] = Σ_{c: src → P} W_c · s_src[t−1]  +  Σ_c bias_c · [t ≥ 1]
    (i, v, s)_P[t] = cuba_lif_step(i_P[t−1], v_P[t−1], a_P[t])          (nirc.neuron)

where ``s_src`` is an input raster row or a population's spikes: every connection takes one
timestep, so input rows presented at step t reach the current at t+1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nirc.neuron import LIFParams, cuba_lif_step


@dataclass
class FloatPopulation:
    name: str
    size: int
    params: LIFParams


@dataclass
class FloatConnection:
    name: str
    src: str
    dst: str
    weight: np.ndarray  # [dst, src]
    bias: np.ndarray | None = None


@dataclass
class FloatState:
    i: dict[str, np.ndarray]
    v: dict[str, np.ndarray]
    refr: dict[str, np.ndarray | None]
    last_spikes: dict[str, np.ndarray]  # spikes (or input row) of the previous step, by source name
    t: int = 0  # steps run since reset (connection biases arrive from step 1 on)


@dataclass
class FloatNetwork:
    inputs: dict[str, int]
    populations: list[FloatPopulation]
    connections: list[FloatConnection]
    _order: list[str] = field(default_factory=list)

    def initial_state(self) -> FloatState:
        z = {p.name: np.zeros(p.size) for p in self.populations}
        return FloatState(
            i={k: v.copy() for k, v in z.items()},
            v={k: v.copy() for k, v in z.items()},
            refr={
                p.name: (np.zeros(p.size, dtype=np.int64) if p.params.refractory > 0 else None)
                for p in self.populations
            },
            last_spikes={
                **{n: np.zeros(s) for n, s in self.inputs.items()},
                **{p.name: np.zeros(p.size) for p in self.populations},
            },
        )

    def run(
        self,
        rasters: dict[str, np.ndarray],
        state: FloatState,
        record_state: bool = False,
        count_active: bool = False,
    ) -> dict[str, np.ndarray]:
        """Advance ``state`` over ``steps`` rows of every input raster; returns spikes per population
        (bool [steps, n]) and, with ``record_state``, ``i/<P>`` and ``v/<P>`` traces.

        With ``count_active``, ``active/<P>`` holds the number of active neuron updates (a neuron
        is active in a step when a spike arrived over a nonzero synapse, a connection bias arrived,
        or it spiked), the quantity the energy model charges at the active rate."""
        steps = len(next(iter(rasters.values()))) if rasters else 0
        out = {f"spikes/{p.name}": np.zeros((steps, p.size), dtype=bool) for p in self.populations}
        if record_state:
            for p in self.populations:
                out[f"i/{p.name}"] = np.zeros((steps, p.size))
                out[f"v/{p.name}"] = np.zeros((steps, p.size))
        # Input-driven currents for all steps at once: row t holds W·x[t−1] (one-step delay).
        drive = {p.name: np.zeros((steps, p.size)) for p in self.populations}
        for c in self.connections:
            if c.src in self.inputs:
                x = np.asarray(rasters[c.src], dtype=np.float64)
                prev = np.vstack([state.last_spikes[c.src][None], x[:-1]]) if steps else x
                drive[c.dst] += prev @ c.weight.T
            if c.bias is not None:
                t = state.t + np.arange(steps)
                drive[c.dst] += (t >= 1)[:, None] * c.bias[None]
        recurrent = [c for c in self.connections if c.src not in self.inputs]
        mats = {c.name: _matrix(c.weight) for c in recurrent}
        received = (
            {p.name: np.zeros((steps, p.size), dtype=bool) for p in self.populations} if count_active else {}
        )
        if count_active:
            for c in self.connections:
                if c.src in self.inputs:
                    x = np.asarray(rasters[c.src], dtype=np.float64) != 0
                    prev = np.vstack([state.last_spikes[c.src][None] != 0, x[:-1]]) if steps else x
                    received[c.dst] |= (prev.astype(np.float64) @ (c.weight != 0).T.astype(np.float64)) > 0
                if c.bias is not None:
                    t = state.t + np.arange(steps)
                    received[c.dst] |= (t >= 1)[:, None] & (c.bias != 0)[None]
            masks = {c.name: _matrix((c.weight != 0).astype(np.float64)) for c in recurrent}
        prev_spikes = {p.name: state.last_spikes[p.name] for p in self.populations}
        for t in range(steps):
            new_spikes = {}
            for p in self.populations:
                a = drive[p.name][t]
                for c in recurrent:
                    if c.dst == p.name:
                        a = a + mats[c.name] @ prev_spikes[c.src]
                        if count_active:
                            received[p.name][t] |= (masks[c.name] @ prev_spikes[c.src]) > 0
                i, v, s, r = cuba_lif_step(state.i[p.name], state.v[p.name], state.refr[p.name], a, p.params)
                state.i[p.name], state.v[p.name], state.refr[p.name] = i, v, r
                new_spikes[p.name] = s.astype(np.float64)
                out[f"spikes/{p.name}"][t] = s
                if record_state:
                    out[f"i/{p.name}"][t], out[f"v/{p.name}"][t] = i, v
            prev_spikes = new_spikes
        if count_active:
            for p in self.populations:
                out[f"active/{p.name}"] = np.array(int((received[p.name] | out[f"spikes/{p.name}"]).sum()))
        if steps:
            for n in self.inputs:
                state.last_spikes[n] = np.asarray(rasters[n][-1], dtype=np.float64)
            state.last_spikes.update(prev_spikes)
        state.t += steps
        return out


SPARSE_MIN_NEURONS = 2048  # below this a dense product is faster (and the default liquid stays dense)
SPARSE_MAX_DENSITY = 0.1


def _matrix(w: np.ndarray):
    """Dense for small or dense weights, CSR for large sparse liquids (10,000 neurons)."""
    if w.shape[0] < SPARSE_MIN_NEURONS or np.count_nonzero(w) > SPARSE_MAX_DENSITY * w.size:
        return w
    import scipy.sparse as sp

    return sp.csr_matrix(w)
