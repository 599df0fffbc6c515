"""numpy target: the float64 reference executor of compiled artifacts (DESIGN §2)."""

from __future__ import annotations

import numpy as np

from nirc.artifact import Artifact
from nirc.energy import Counters
from nirc.errors import NircError
from nirc.floatsim import FloatConnection, FloatNetwork, FloatPopulation
from nirc.hostprog import ControlSampleMixin, check_raster, fanout, hop_costs, host_side
from nirc.neuron import LIFParams
from nirc.targets import FLOAT_TARGETS


def float_network(art: Artifact) -> FloatNetwork:
    m = art.manifest
    pops = []
    for name, p in m["populations"].items():
        b = f"populations/{name}"
        pops.append(
            FloatPopulation(
                name,
                int(p["size"]),
                LIFParams(
                    art.array(f"{b}/delta_i"),
                    art.array(f"{b}/delta_v"),
                    art.array(f"{b}/v_th"),
                    art.array(f"{b}/bias"),
                    int(p["refractory"]),
                ),
            )
        )
    conns = [
        FloatConnection(
            c,
            art.string(f"connections/{c}/src"),
            art.string(f"connections/{c}/dst"),
            art.array(f"connections/{c}/weight"),
            art.arrays.get(f"connections/{c}/bias"),
        )
        for c in m["connections"]
    ]
    return FloatNetwork({n: int(i["size"]) for n, i in m["inputs"].items()}, pops, conns)


class NumpyExecutor(ControlSampleMixin):
    target = "numpy"

    def __init__(self, art: Artifact, allow_targets: tuple[str, ...] = FLOAT_TARGETS):
        if art.target not in allow_targets:
            raise NircError(
                f"{art.path}: artifact is for target {art.target!r}, not numpy; compile with --target numpy"
            )
        self.art = art
        self.net = float_network(art)
        self.inputs = dict(self.net.inputs)
        self.host = host_side(art) if art.manifest.get("host") else None
        self._fanout = {s: fanout(art, s) for s in [*self.inputs, *art.population_names()]}
        self._hops = {p: hop_costs(art, p) for p in art.population_names()}
        self.counters = Counters()
        self.reset()

    def reset(self) -> None:
        self.state = self.net.initial_state()
        if self.host is not None:
            self.host.encoder.reset()

    def reset_counters(self) -> None:
        self.counters = Counters()

    def _count(self, rasters: dict[str, np.ndarray], out: dict[str, np.ndarray]) -> None:
        c = self.counters
        steps = len(next(iter(rasters.values())))
        c.steps += steps
        for n, r in rasters.items():
            per = np.asarray(r != 0, dtype=np.int64).sum(0)
            c.input_spikes += int(per.sum())
            c.synops += int(per @ self._fanout[n])
        for p in self.net.populations:
            per = out[f"spikes/{p.name}"].sum(0).astype(np.int64)
            c.spikes += int(per.sum())
            c.synops += int(per @ self._fanout[p.name])
            ew, ns = self._hops[p.name]
            c.hops_ew += int(per @ ew)
            c.hops_ns += int(per @ ns)
            active = int(out[f"active/{p.name}"])
            c.updates_active += active
            c.updates_inactive += steps * p.size - active

    def run_raster(self, raster: np.ndarray) -> dict[str, np.ndarray]:
        if len(self.inputs) != 1:
            raise NircError(
                f"{self.art.path}: the graph has {len(self.inputs)} inputs; pass one raster per input"
            )
        name, width = next(iter(self.inputs.items()))
        r = check_raster(raster, width, self.art.manifest["inputs"][name]["kind"], self.art.path)
        rasters = {name: r.astype(np.float64)}
        out = self.net.run(rasters, self.state, count_active=True)
        self._count(rasters, out)
        return {k: v for k, v in out.items() if k.startswith("spikes/")}

    def counts_for(self, x_raw: np.ndarray) -> np.ndarray:
        """Spike counts [N, n] for N consecutive samples (state carries over)."""
        h = self._need_host()
        raster = h.encode(x_raw)
        spikes = self.run_raster(raster)[f"spikes/{h.window}"]
        return spikes.reshape(-1, h.steps, spikes.shape[1]).sum(1)


def load(art: Artifact, **_options) -> NumpyExecutor:
    return NumpyExecutor(art)
