"""Run an integer network on Lava's bit-accurate Loihi-1 process models, for `nirc bench --lava`.

Lava (``lava-nc`` 0.10) needs Python < 3.11 and nirc's torch pin a 3.11 wheel, so the two rarely share an
environment: ``nirc bench`` writes the network and the raster to a plain ``.npz`` and runs this script
with the interpreter of an environment that has Lava (``--lava-python``). It imports numpy and Lava only.

Network file (written by :func:`nirc.commands.bench_lava.export_network`): ``raster`` [T, channels]
uint8; ``structure``, a JSON string ``{"inputs": {name: size}, "populations": [name...],
"connections": [{"name", "src", "dst"}...]}``; per population ``pop/<P>/{du,dv,vth,bias_mant,
bias_exp}`` [size]; per connection ``conn/<C>/w`` [dst, src] int and ``conn/<C>/e``; the inputs'
channels sit side by side in the raster in the order of ``inputs``.

The network maps onto Lava's processes as DESIGN §3 says they agree: a ``RingBuffer`` source presents
raster row t at step t; each connection is a ``Dense`` (weight mantissas, ``weight_exp``, 8 weight bits,
the one-step delay of §3 step 1); each population a ``LIF`` per group of neurons sharing (du, dv, vth),
since Lava's LIF has one decay and threshold per process (``PyLifModelBitAcc``, ``Loihi1SimCfg``
fixed_pt); spikes are recorded by a ``RingBuffer`` sink per group. Refractory periods and non-spiking
populations have no Lava counterpart here, and such networks are refused.

Prints one JSON line: steps, seconds to build the processes, to run the first step (Lava compiles
and starts its runtime there) and the other steps, and the steps/s of those; writes the spikes of
every population (``spikes/<P>`` bool [T, size]) to the output ``.npz``.

    python lava_runner.py network.npz spikes.npz
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np


def groups_of(pop: dict) -> list[np.ndarray]:
    """Index arrays of the neurons sharing (du, dv, vth), in order of first appearance."""
    key = np.stack([pop["du"], pop["dv"], pop["vth"]], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    return [np.flatnonzero(inverse.ravel() == g) for g in order]


def main(argv: list[str]) -> int:
    from lava.magma.core.run_conditions import RunSteps
    from lava.magma.core.run_configs import Loihi1SimCfg
    from lava.proc.dense.process import Dense
    from lava.proc.io.sink import RingBuffer as Sink
    from lava.proc.io.source import RingBuffer as Source
    from lava.proc.lif.process import LIF

    net_path, out_path = argv
    f = np.load(net_path)
    st = json.loads(str(f["structure"]))
    raster = f["raster"]
    steps = raster.shape[0]
    t0 = time.perf_counter()
    sources, col = {}, 0
    for name, size in st["inputs"].items():
        sources[name] = Source(data=raster[:, col : col + size].T.astype(np.int32))
        col += size
    pops, lifs, sinks = {}, {}, {}
    for p in st["populations"]:
        pop = {k: f[f"pop/{p}/{k}"] for k in ("du", "dv", "vth", "bias_mant", "bias_exp")}
        pops[p] = groups_of(pop)
        for g, idx in enumerate(pops[p]):
            i0 = idx[0]
            lif = LIF(
                shape=(len(idx),),
                du=int(pop["du"][i0]),
                dv=int(pop["dv"][i0]),
                vth=int(pop["vth"][i0]),
                bias_mant=pop["bias_mant"][idx].astype(np.int32),
                bias_exp=pop["bias_exp"][idx].astype(np.int32),
            )
            sink = Sink(shape=(len(idx),), buffer=steps)
            lif.s_out.connect(sink.a_in)
            lifs[p, g], sinks[p, g] = lif, sink
    for c in st["connections"]:
        w, e = f[f"conn/{c['name']}/w"], int(f[f"conn/{c['name']}/e"])
        src_parts = (
            [(sources[c["src"]].s_out, np.arange(w.shape[1]))]
            if c["src"] in sources
            else [(lifs[c["src"], g].s_out, idx) for g, idx in enumerate(pops[c["src"]])]
        )
        for g, rows in enumerate(pops[c["dst"]]):
            for port, cols in src_parts:
                block = w[np.ix_(rows, cols)].astype(np.int32)
                if not block.any():
                    continue
                dense = Dense(weights=block, weight_exp=e, num_weight_bits=8)
                port.connect(dense.s_in)
                dense.a_out.connect(lifs[c["dst"], g].a_in)
    cfg = Loihi1SimCfg(select_tag="fixed_pt", select_sub_proc_model=True)
    anchor = next(iter(lifs.values()))
    build = time.perf_counter() - t0
    # the first step compiles the process models and starts Lava's runtime: timed on its own
    t1 = time.perf_counter()
    anchor.run(condition=RunSteps(num_steps=1), run_cfg=cfg)
    start = time.perf_counter() - t1
    t2 = time.perf_counter()
    if steps > 1:
        anchor.run(condition=RunSteps(num_steps=steps - 1), run_cfg=cfg)
    run = time.perf_counter() - t2
    out = {}
    for p, groups in pops.items():
        size = sum(len(i) for i in groups)
        s = np.zeros((steps, size), bool)
        for g, idx in enumerate(groups):
            s[:, idx] = sinks[p, g].data.get().T != 0
        out[f"spikes/{p}"] = s
    anchor.stop()
    np.savez(out_path, **out)
    rate = (steps - 1) / run if steps > 1 else float("nan")
    print(json.dumps({"steps": steps, "build_s": build, "start_s": start, "run_s": run, "steps_per_s": rate}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
