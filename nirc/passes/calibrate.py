"""calibrate: run the float reference on a calibration raster and record ranges and traffic.

The quantizer takes its scales from the ranges (max |i|, max |v|), the partitioner its traffic
weights from the spike counts. The raster is the model's own encoded training data when the
model file carries it, else seeded random spikes (and a warning says so).
"""

from __future__ import annotations

import numpy as np

from nirc.floatsim import FloatConnection, FloatNetwork, FloatPopulation
from nirc.ir import Graph, is_spiking
from nirc.neuron import LIFParams
from nirc.passes.base import CompileContext


def float_network(g: Graph) -> FloatNetwork:
    return FloatNetwork(
        inputs={n: i.size for n, i in g.inputs.items()},
        populations=[
            FloatPopulation(
                p.name,
                p.size,
                LIFParams(p.delta_i, p.delta_v, p.v_th, p.bias, p.refractory, is_spiking(p.kind)),
            )
            for p in g.populations.values()
        ],
        connections=[FloatConnection(c.name, c.src, c.dst, c.weight, c.bias) for c in g.connections.values()],
    )


def calibration_rasters(g: Graph, ctx: CompileContext, steps: int = 2000, rate: float = 0.1) -> dict:
    given = ctx.calibration.get("raster")
    if given is not None and len(g.inputs) == 1:
        return {next(iter(g.inputs)): np.asarray(given, dtype=np.float64)}
    steps = int(min(steps, max(200, 2e8 // max(1, sum(p.size for p in g.populations.values()) ** 2))))
    ctx.warnings.append(
        f"calibration: no recorded input; using {steps} steps of seeded random spikes "
        f"at rate {rate} per channel"
    )
    rng = np.random.default_rng(1234)
    return {n: (rng.random((steps, i.size)) < rate).astype(np.float64) for n, i in g.inputs.items()}


# the run goes chunk by chunk (its input drive and spikes per chunk), the state reduced to its
# ranges as it runs (float64 i and v of every step would be 3.2 GB for 2000 steps of a
# 100,000-neuron liquid)
TRACE_BYTES = 1 << 28


def run_for_ranges(
    net: FloatNetwork, rasters: dict[str, np.ndarray], steps: int, reset_every: int | None = None
) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, float]]:
    """Spikes (bool [steps, n]) and max |i|, max |v| of every population over the run; with
    ``reset_every`` the state restarts every that many steps (a per-sample reset)."""
    n_total = max(1, sum(p.size for p in net.populations))
    chunk = reset_every or max(1, TRACE_BYTES // (16 * n_total))
    state = net.initial_state()
    spikes = {p.name: np.zeros((steps, p.size), dtype=bool) for p in net.populations}
    max_i = {p.name: 0.0 for p in net.populations}
    max_v = {p.name: 0.0 for p in net.populations}
    for a in range(0, steps, chunk):
        b = min(steps, a + chunk)
        if reset_every:
            state = net.initial_state()
        out = net.run({k: r[a:b] for k, r in rasters.items()}, state, state_ranges=True)
        for p in net.populations:
            spikes[p.name][a:b] = out[f"spikes/{p.name}"]
            max_i[p.name] = max(max_i[p.name], float(out[f"max_abs_i/{p.name}"].max(initial=0)))
            max_v[p.name] = max(max_v[p.name], float(out[f"max_abs_v/{p.name}"].max(initial=0)))
    return spikes, max_i, max_v


class Calibrate:
    name = "calibrate"
    requires = frozenset({"normalized"})
    ensures = frozenset({"calibrated"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        rasters = calibration_rasters(g, ctx)
        net = float_network(g)
        steps = len(next(iter(rasters.values())))
        T = int(g.discretization.steps_per_sample)
        reset = g.host is not None and g.host.reset_per_sample and steps >= T
        if reset:  # the state restarts at every sample on every target: calibrate the ranges that way
            steps -= steps % T
            rasters = {k: r[:steps] for k, r in rasters.items()}
        spikes, max_i, max_v = run_for_ranges(net, rasters, steps, reset_every=T if reset else None)
        rep = {"steps": steps, "populations": {}}
        for p in g.populations.values():
            s = spikes[p.name]
            counts = s.sum(0)
            ctx.calibration[p.name] = {
                "spike_counts": counts,
                "max_abs_i": max_i[p.name],
                "max_abs_v": max_v[p.name],
                "spikes": s,
            }
            rep["populations"][p.name] = {
                "spikes": int(counts.sum()),
                "rate_per_step": float(s.mean()) if s.size else 0.0,
                "max_abs_i": max_i[p.name],
                "max_abs_v": max_v[p.name],
            }
            if counts.sum() == 0 and is_spiking(p.kind):
                ctx.warnings.append(f"calibration: population {p.name} produced no spikes in {steps} steps")
        for n, r in rasters.items():
            ctx.calibration[n] = {"spike_counts": r.sum(0), "raster": r}
        g.reports[self.name] = rep
        return g
