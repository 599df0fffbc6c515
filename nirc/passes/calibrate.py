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


class Calibrate:
    name = "calibrate"
    requires = frozenset({"normalized"})
    ensures = frozenset({"calibrated"})

    def run(self, g: Graph, ctx: CompileContext) -> Graph:
        rasters = calibration_rasters(g, ctx)
        net = float_network(g)
        steps = len(next(iter(rasters.values())))
        T = int(g.discretization.steps_per_sample)
        if g.host is not None and g.host.reset_per_sample and steps >= T:
            # the state restarts at every sample on every target: calibrate the ranges that way
            runs = [
                net.run({k: r[a : a + T] for k, r in rasters.items()}, net.initial_state(), True)
                for a in range(0, steps - steps % T, T)
            ]
            out = {k: np.concatenate([o[k] for o in runs]) for k in runs[0]}
            rasters = {k: r[: steps - steps % T] for k, r in rasters.items()}
            steps -= steps % T
        else:
            out = net.run(rasters, net.initial_state(), record_state=True)
        rep = {"steps": steps, "populations": {}}
        for p in g.populations.values():
            s, i, v = out[f"spikes/{p.name}"], out[f"i/{p.name}"], out[f"v/{p.name}"]
            counts = s.sum(0)
            ctx.calibration[p.name] = {
                "spike_counts": counts,
                "max_abs_i": float(np.abs(i).max(initial=0)),
                "max_abs_v": float(np.abs(v).max(initial=0)),
                "spikes": s,
            }
            rep["populations"][p.name] = {
                "spikes": int(counts.sum()),
                "rate_per_step": float(s.mean()),
                "max_abs_i": float(np.abs(i).max(initial=0)),
                "max_abs_v": float(np.abs(v).max(initial=0)),
            }
            if counts.sum() == 0 and is_spiking(p.kind):
                ctx.warnings.append(f"calibration: population {p.name} produced no spikes in {steps} steps")
        for n, r in rasters.items():
            ctx.calibration[n] = {"spike_counts": r.sum(0), "raster": r}
        g.reports[self.name] = rep
        return g
